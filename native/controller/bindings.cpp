// controller._native: the compiled controller cycle for controller/engine.py (the engine API both engines
// implement) and the filter's equality tests against filterpy (tests/native/test_controller_native.py).
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/function.h>
#include <nanobind/stl/map.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <cstring>

#include "controller/engine.hpp"
#include "controller/native_config.hpp"
#include "hil/lockstep.hpp"
#include "hil/secoc.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace ctrl;

namespace {

nb::bytes record_raw(Engine& e, uint32_t seq) {
  uint8_t buf[RAW_RECORD_SIZE];
  pack_raw(e.core().record(), seq, buf);
  return nb::bytes(reinterpret_cast<const char*>(buf), RAW_RECORD_SIZE);
}

nb::bytes frame_bytes(const hil::RawFrame& f) { return nb::bytes(reinterpret_cast<const char*>(&f), sizeof f); }

int receive(Engine& e, const nb::bytes& blob) {
  const size_t n = blob.size() / sizeof(hil::RawFrame);
  if (n * sizeof(hil::RawFrame) != blob.size()) throw nb::value_error("frames: whole 24-byte records (hil.frames)");
  if (reinterpret_cast<uintptr_t>(blob.c_str()) % alignof(hil::RawFrame) == 0)
    return e.receive(reinterpret_cast<const hil::RawFrame*>(blob.c_str()), n);
  int flags = 0;  // (a bytes object's data is aligned in CPython; copied when it is not)
  for (size_t i = 0; i < n; ++i) {
    hil::RawFrame f;
    std::memcpy(&f, blob.c_str() + i * sizeof f, sizeof f);
    flags |= e.receive(&f, 1);
  }
  return flags;
}

nb::bytes command(Engine& e, double now) {
  hil::RawFrame f;
  e.command(now, f);
  return frame_bytes(f);
}

nb::bytes finish(Engine& e) {
  hil::RawFrame f;
  return e.finish(f) ? frame_bytes(f) : nb::bytes("", 0);
}

// The in-process lockstep driver's port (hil/lockstep.hpp): `step` on records in place of bytes objects.
nb::capsule lockstep_port(Engine& engine) {
  auto* p = new hil::LockstepPort;
  p->self = &engine;
  p->step = [](void* s, const hil::RawFrame* in, int n, double now, hil::RawFrame* out) noexcept {
    try {
      Engine& e = *static_cast<Engine*>(s);
      e.receive(in, static_cast<size_t>(n));
      e.command(now, out[0]);
      return e.finish(out[1]) ? 2 : 1;
    } catch (nb::python_error& err) {  // the move check is Python (controller.feasibility)
      err.restore();
    } catch (const std::exception& err) {
      PyErr_SetString(PyExc_RuntimeError, err.what());
    }
    return -1;
  };
  return nb::capsule(p, hil::PORT_CAPSULE, [](void* q) noexcept { delete static_cast<hil::LockstepPort*>(q); });
}

nb::bytes step(Engine& e, const nb::bytes& blob, double now) {
  receive(e, blob);
  hil::RawFrame f[2];
  e.command(now, f[0]);
  const bool status = e.finish(f[1]);
  return nb::bytes(reinterpret_cast<const char*>(f), (status ? 2 : 1) * sizeof(hil::RawFrame));
}

template <int NZ>
std::tuple<VecN, MatN> update_n(const VecN& x, const MatN& P, const Eigen::VectorXd& z, const Eigen::MatrixXd& R,
                                const Eigen::MatrixXd& H) {
  VecN x1 = x;
  MatN P1 = P;
  kf_update<NZ>(x1, P1, z, R, H);
  return {x1, P1};
}

}  // namespace

NB_MODULE(_native, m) {
  m.doc() = "mobman-hil compiled controller cycle (mirrors controller/core.py; controller/engine.py is its API)";
  m.attr("RAW_RECORD_SIZE") = RAW_RECORD_SIZE;
  m.attr("RX_ENCODER") = static_cast<int>(RX_ENCODER);
  m.attr("RX_SYNC") = static_cast<int>(RX_SYNC);

  // filterpy's equations, for the equality tests (x of NX = 21 states, z of 1..3)
  m.def(
      "kf_predict",
      [](const VecN& x, const MatN& P, const MatN& F, const MatN& Q, const Vec6& u, const MatN6& B) {
        VecN x1 = x;
        MatN P1 = P;
        kf_predict(x1, P1, F, Q, u, B);
        return std::make_tuple(x1, P1);
      },
      "x"_a, "P"_a, "F"_a, "Q"_a, "u"_a, "B"_a);
  m.def(
      "kf_update",
      [](const VecN& x, const MatN& P, const Eigen::VectorXd& z, const Eigen::MatrixXd& R, const Eigen::MatrixXd& H) {
        const auto nz = z.size();
        if (R.rows() != nz || R.cols() != nz || H.rows() != nz || H.cols() != NX)
          throw nb::value_error("kf_update: z (n), R (n x n), H (n x 21)");
        if (nz == 1) return update_n<1>(x, P, z, R, H);
        if (nz == 2) return update_n<2>(x, P, z, R, H);
        if (nz == 3) return update_n<3>(x, P, z, R, H);
        throw nb::value_error("kf_update: 1 to 3 measurements");
      },
      "x"_a, "P"_a, "z"_a, "R"_a, "H"_a);

  nb::class_<Engine>(m, "Engine")
      .def(
          "__init__",
          [](Engine* self, const nb::dict& cfg, const std::string& model, const Vec6& G_body,
             const std::vector<std::string>& consumed, const std::map<std::string, nb::bytes>& keys,
             bool require_auth, int max_counter_delta, hil::TripGet trip_get, hil::TripSet trip_set) {
            new (self) Engine(parse_config(cfg), model, G_body,
                              codec_config(consumed, keys, require_auth, max_counter_delta),
                              hil::TripStore{std::move(trip_get), std::move(trip_set)});
          },
          "config"_a, "model"_a, "G_body"_a, "consumed"_a, "keys"_a, "require_auth"_a, "max_counter_delta"_a,
          "trip_get"_a, "trip_set"_a)
      .def("receive", &receive, "frames"_a, "Decode and queue raw frames (hil.frames); returns their RX_* flags.")
      .def_prop_ro("sync_step", [](Engine& e) { return e.core().sync_step(); })
      .def("command", &command, "now"_a, "The cycle up to its command: the VALVE_CMD frame.")
      .def("finish", &finish, "The rest of the cycle: the CTRL_STATUS frame when due, else b''.")
      .def("step", &step, "frames"_a, "now"_a, "receive + command + finish: the frames to send.")
      .def("lockstep_port", &lockstep_port,
           "This engine's port for hil._native.lockstep (the in-process driver; valid while the engine lives).")
      .def("start_log", &Engine::start_log, "cycles"_a = 0,
           "Record every cycle from now on (controller.record.CycleLog's form), room for `cycles` made up front.")
      .def(
          "take_log",
          [](Engine& e) {
            std::vector<uint8_t> records;
            std::vector<std::pair<double, std::string>> refusals;
            e.take_log(records, refusals);
            return std::make_pair(nb::bytes(reinterpret_cast<const char*>(records.data()), records.size()),
                                  refusals);
          },
          "The records since start_log (or the last take_log), and the refusal texts at their changes.")
      .def("hello",
           [](Engine& e) {
             hil::RawFrame f;
             e.hello(f);
             return frame_bytes(f);
           })
      .def("neutral",
           [](Engine& e) {
             hil::RawFrame f;
             e.valve(false, Vec3::Zero(), f);
             return frame_bytes(f);
           })
      .def("status",
           [](Engine& e) {
             hil::Values v;
             e.core().status(v);
             return std::vector<double>(v.begin(), v.begin() + dbc::MESSAGES[dbc::CTRL_STATUS::INDEX].n_signals);
           })
      .def("record_raw", &record_raw, "seq"_a = 0)
      .def(
          "attach_ring",
          [](Engine& e, nb::ndarray<uint8_t, nb::ndim<1>, nb::c_contig, nb::device::cpu> buf, uint64_t slots) {
            if (buf.shape(0) < hil::RingProducer::HEADER + slots * hil::RingProducer::SLOT)
              throw nb::value_error("attach_ring: the buffer is smaller than its slots");
            e.ring.attach(buf.data(), slots);
          },
          "buffer"_a, "slots"_a,
          "Write each cycle's record into this telemetry ring (hil.telemetry.ring); the buffer must outlive "
          "detach_ring.")
      .def("detach_ring", [](Engine& e) { e.ring.detach(); })
      .def("offer_ring", &Engine::offer_ring, "The last cycle's record into the ring: WRITTEN | MAIL flags.")
      .def("codec_stats", [](Engine& e) { return e.codec().stats(); })
      .def_prop_ro("codec_rejected_total", [](Engine& e) { return e.codec().rejected_total(); })
      .def_prop_ro("refused", [](Engine& e) { return e.core().record().refused; })
      .def_prop_ro("state", [](Engine& e) { return static_cast<int>(e.core().state()); })
      .def_prop_ro("latched", [](Engine& e) { return e.core().latched(); })
      .def_prop_ro("console_enable", [](Engine& e) { return e.core().requests().enable; })
      .def_prop_ro("estop", [](Engine& e) { return e.core().requests().estop(); })
      .def_prop_ro("rejected_total", [](Engine& e) { return e.core().rejected_total(); })
      .def_prop_rw(
          "overruns", [](Engine& e) { return e.core().overruns; }, [](Engine& e, long n) { e.core().overruns = n; })
      .def_prop_ro("shoulder_V", [](Engine& e) { return Vec3(e.core().shoulder_V()); })
      .def_prop_ro("q", [](Engine& e) { return Vec3(e.core().q()); })
      .def(
          "latest",
          [](Engine& e, int msg) -> nb::object {
            if (msg < 0 || msg >= dbc::N_MESSAGES || !e.core().has_latest(msg)) return nb::none();
            const auto& v = e.core().latest(msg);
            return nb::cast(std::vector<double>(v.begin(), v.begin() + dbc::MESSAGES[msg].n_signals));
          },
          "msg"_a)
      .def("goal_blocker", [](Engine& e, double now) { return e.core().goal_blocker(now); }, "now"_a)
      .def("target_blocker", [](Engine& e, const Vec3& t) { return e.core().target_blocker(t); }, "target_V"_a)
      .def(
          "move_blocker",
          [](Engine& e, const Vec3& t, double duration, int profile, double now) {
            return e.core().move_blocker(t, duration, static_cast<Profile>(profile), now);
          },
          "target_V"_a, "duration"_a, "profile"_a, "now"_a)
      .def(
          "set_feasibility",
          [](Engine& e, std::function<std::string(const Vec3&, const Vec3&, double, int, const Vec3&, int)> f) {
            e.core().feasibility = std::move(f);
          },
          "check"_a, "The move check (controller.feasibility): called once per move request, never per cycle.")
      .def(
          "start_line",
          [](Engine& e, const Vec3& target, double now, double duration, int profile, int move_id) {
            e.core().start_line(target, now, duration, static_cast<Profile>(profile), move_id);
          },
          "target_V"_a, "now"_a, "duration"_a, "profile"_a, "move_id"_a)
      .def("remote_disable", [](Engine& e) { e.core().remote_disable(); })
      .def_prop_rw("bus_fault", [](Engine& e) { return e.core().bus_fault; },
                   [](Engine& e, bool on) { e.core().bus_fault = on; })
      .def("remote_enable_edge", [](Engine& e) { e.core().remote_enable_edge(); })
      // the estimator and the observer, for the equality tests
      .def_prop_ro("has_estimator", [](Engine& e) { return e.core().estimator() != nullptr; })
      .def_prop_ro("est_x", [](Engine& e) { return VecN(e.core().estimator()->x); })
      .def_prop_ro("est_P", [](Engine& e) { return MatN(e.core().estimator()->P); })
      .def(
          "set_continuous",
          [](Engine& e, const nb::dict& d) {
            ContinuousState s;
            if (e.core().estimator() != nullptr) {
              s.x = nb::cast<VecN>(d["x"]);
              s.P = nb::cast<MatN>(d["P"]);
              s.usnd_hist = nb::cast<std::vector<double>>(d["usnd_hist"]);
            }
            s.obs_q = nb::cast<Vec3>(d["obs_q"]);
            s.obs_qd = nb::cast<Vec3>(d["obs_qd"]);
            s.obs_qdd = nb::cast<Vec3>(d["obs_qdd"]);
            s.obs_a_d = nb::cast<Vec3>(d["obs_a_d"]);
            s.obs_tau = nb::cast<Vec3>(d["obs_tau"]);
            s.limiter_prev = nb::cast<Vec3>(d["limiter_prev"]);
            s.q_des = nb::cast<Vec3>(d["q_des"]);
            s.qs_prev = nb::cast<Vec6>(d["qs_prev"]);
            s.qs_rate = nb::cast<Vec6>(d["qs_rate"]);
            e.core().set_continuous(s);
          },
          "state"_a, "Copy the reference's continuous state in (the per-cycle equality tests only).")
      .def_prop_ro("est_F", [](Engine& e) { return MatN(e.core().estimator()->F); })
      .def_prop_ro("est_B", [](Engine& e) { return MatN6(e.core().estimator()->B); })
      .def_prop_ro("est_Q", [](Engine& e) { return MatN(e.core().estimator()->Q); })
      .def_prop_ro("est_inputs",
                   [](Engine& e) {
                     const VehicleEstimator* v = e.core().estimator();
                     return std::make_tuple(Mat6(v->last_M()), Mat6(v->last_K()), Mat64(v->last_W()),
                                            Vec6(v->last_u()));
                   })
      .def("est_update_inclinometer",
           [](Engine& e, double p, double r, double now) { return e.core().estimator()->update_inclinometer(p, r, now); })
      .def("est_update_ultrasonic",
           [](Engine& e, double rng, double now) { return e.core().estimator()->update_ultrasonic(rng, now); })
      .def(
          "est_update_arm_force",
          [](Engine& e, const Vec3& d_tau, const Mat34& S_m, double now, std::optional<Vec3> extra) {
            return e.core().estimator()->update_arm_force(d_tau, S_m, now, extra ? &*extra : nullptr);
          },
          "d_tau"_a, "S_m"_a, "now"_a, "sigma_extra"_a = nb::none())
      .def("est_track",
           [](Engine& e, const std::string& name) {
             VehicleEstimator* v = e.core().estimator();
             const SensorTrack& t = name == "incl" ? v->incl : name == "usnd" ? v->usnd : v->arm;
             return std::make_tuple(t.accepted, t.gated, t.gated_in_row, t.resets, t.last_nis, t.nis_sum);
           })
      .def("reset_tracks",
           [](Engine& e) {
             VehicleEstimator* v = e.core().estimator();
             v->incl.gated_in_row = v->usnd.gated_in_row = v->arm.gated_in_row = 0;
           })
      .def_prop_ro("obs_qd", [](Engine& e) { return Vec3(e.core().observer().qd()); })
      .def_prop_ro("obs_a_d", [](Engine& e) { return Vec3(e.core().observer().a_d()); });
}
