// controller._native: the compiled controller cycle for controller/engine.py (the engine API both engines
// implement) and the filter's equality tests against filterpy (tests/native/test_controller_native.py).
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <cstring>

#include "controller/core.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace ctrl;

namespace {

// -- the configuration, from the nested dict controller/engine.py builds out of the validated ControllerConfig --
double num(const nb::dict& d, const char* k) { return nb::cast<double>(d[k]); }
bool flag(const nb::dict& d, const char* k) { return nb::cast<bool>(d[k]); }
Vec3 vec3(const nb::dict& d, const char* k) {
  const auto v = nb::cast<std::vector<double>>(d[k]);
  if (v.size() != 3) throw nb::value_error((std::string(k) + ": 3 values expected").c_str());
  return Vec3(v[0], v[1], v[2]);
}
nb::dict sub(const nb::dict& d, const char* k) { return nb::cast<nb::dict>(d[k]); }

ControllerConfig parse_config(const nb::dict& c) {
  ControllerConfig cfg;
  cfg.dt = num(c, "dt");
  cfg.max_rejected_per_s = num(c, "max_rejected_per_s");
  const auto timeouts = nb::cast<std::vector<double>>(c["timeouts"]);
  if (timeouts.size() != static_cast<size_t>(dbc::N_MESSAGES)) throw nb::value_error("timeouts: one per DBC message");
  std::copy(timeouts.begin(), timeouts.end(), cfg.timeouts.begin());
  cfg.gravity = num(c, "gravity");
  const nb::dict e = sub(c, "estimator");
  EstimatorConfig& est = cfg.estimator;
  const nb::dict s = sub(e, "suspension");
  for (auto corner : nb::cast<std::vector<std::vector<double>>>(s["corners"])) {
    if (corner.size() != 3) throw nb::value_error("suspension corners: 3 coordinates each");
    est.suspension.corners.emplace_back(corner[0], corner[1], corner[2]);
  }
  est.suspension.stiffness = vec3(s, "stiffness");
  est.suspension.damping = vec3(s, "damping");
  est.inclinometer_position = vec3(e, "inclinometer_position");
  est.inclinometer_cutoff_hz = num(e, "inclinometer_cutoff_hz");
  est.ultrasonic_position = vec3(e, "ultrasonic_position");
  est.ground_clearance = num(e, "ground_clearance");
  est.ultrasonic_latency = num(e, "ultrasonic_latency");
  est.sigma_inclinometer = num(e, "sigma_inclinometer");
  est.sigma_ultrasonic = num(e, "sigma_ultrasonic");
  const auto sa = nb::cast<std::vector<double>>(e["sigma_accel"]);
  if (sa.size() != 6) throw nb::value_error("sigma_accel: 6 values expected");
  for (int i = 0; i < 6; ++i) est.sigma_accel[i] = sa[static_cast<size_t>(i)];
  est.sigma_disturbance = num(e, "sigma_disturbance");
  est.mass_uncertainty = num(e, "mass_uncertainty");
  est.sigma_ee_force = num(e, "sigma_ee_force");
  est.sigma_joint_torque = num(e, "sigma_joint_torque");
  est.arm_force_period = num(e, "arm_force_period");
  est.enable_after = num(e, "enable_after");
  const auto gate = nb::cast<std::vector<double>>(e["gate"]);
  if (gate.size() != 3) throw nb::value_error("gate: the chi-square thresholds of 1, 2 and 3 dof");
  for (int i = 0; i < 3; ++i) est.gate[static_cast<size_t>(i + 1)] = gate[static_cast<size_t>(i)];
  est.gate_reset_after = nb::cast<int>(e["gate_reset_after"]);
  est.degraded_after = num(e, "degraded_after");
  est.fault_after = num(e, "fault_after");
  const nb::dict pd = sub(c, "pd");
  cfg.pd.bandwidth_hz = num(pd, "bandwidth_hz");
  cfg.pd.zeta = num(pd, "zeta");
  cfg.pd.gravity_compensation = flag(pd, "gravity_compensation");
  cfg.pd.valve_lag_in_design = flag(pd, "valve_lag_in_design");
  const nb::dict jt = sub(c, "jt");
  cfg.jt.kp = vec3(jt, "kp");
  cfg.jt.kd = vec3(jt, "kd");
  cfg.jt.gravity_compensation = flag(jt, "gravity_compensation");
  const nb::dict a = sub(c, "actuators");
  cfg.actuators.rated_torque = vec3(a, "rated_torque");
  cfg.actuators.lag = vec3(a, "lag");
  cfg.actuators.viscous_friction = vec3(a, "viscous_friction");
  cfg.actuators.observer_bandwidth_hz = num(a, "observer_bandwidth_hz");
  const nb::dict l = sub(c, "limits");
  cfg.limits.cmd_max = vec3(l, "cmd_max");
  cfg.limits.cmd_rate_max = num(l, "cmd_rate_max");
  cfg.limits.saturation_fault_after = num(l, "saturation_fault_after");
  cfg.limits.max_tracking_error = num(l, "max_tracking_error");
  cfg.limits.joint_margin = num(l, "joint_margin");
  for (nb::handle h : nb::cast<nb::list>(c["moves"])) {
    const nb::dict m = nb::cast<nb::dict>(h);
    MoveConfig mv;
    mv.id = nb::cast<int>(m["id"]);
    mv.name = nb::cast<std::string>(m["name"]);
    mv.target = vec3(m, "target");
    mv.duration = num(m, "duration");
    mv.profile = static_cast<Profile>(nb::cast<int>(m["profile"]));
    cfg.moves.push_back(mv);
  }
  cfg.operator_heartbeat = flag(c, "operator_heartbeat");
  cfg.plant_status_required = flag(c, "plant_status_required");
  return cfg;
}

// -- decoded frames across the boundary (until the compiled codec decodes raw frames here): `<iid` + values --
struct DecodedRecord {
  int32_t msg;
  int32_t reason;  // hil::Reason (0: accepted)
  double t;
  double values[dbc::MAX_SIGNALS];
};
static_assert(sizeof(DecodedRecord) == 16 + 8 * dbc::MAX_SIGNALS, "controller/engine.py packs '<iid11d'");

nb::bytes record_raw(const ControllerCore& c, uint32_t seq) {
  uint8_t buf[RAW_RECORD_SIZE];
  pack_raw(c.record(), seq, buf);
  return nb::bytes(reinterpret_cast<const char*>(buf), RAW_RECORD_SIZE);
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
  m.attr("DECODED_RECORD_SIZE") = static_cast<int>(sizeof(DecodedRecord));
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

  nb::class_<ControllerCore>(m, "Core")
      .def(
          "__init__",
          [](ControllerCore* self, const nb::dict& cfg, const std::string& model, const Vec6& G_body) {
            new (self) ControllerCore(parse_config(cfg), model, G_body);
          },
          "config"_a, "model"_a, "G_body"_a)
      .def(
          "take_decoded",
          [](ControllerCore& c, nb::bytes blob) {
            const size_t n = blob.size() / sizeof(DecodedRecord);
            if (n * sizeof(DecodedRecord) != blob.size()) throw nb::value_error("take_decoded: whole records only");
            int flags = 0;
            hil::Decoded dec;
            for (size_t i = 0; i < n; ++i) {
              DecodedRecord r;
              std::memcpy(&r, blob.c_str() + i * sizeof(DecodedRecord), sizeof r);
              dec.msg = r.msg;
              dec.reason = static_cast<hil::Reason>(r.reason);
              dec.t = r.t;
              std::memcpy(dec.values.data(), r.values, sizeof r.values);
              flags |= c.take(dec);
            }
            return flags;
          },
          "records"_a, "Queue decoded frames and rejections for the coming cycle; returns their RX_* flags.")
      .def_prop_ro("sync_step", &ControllerCore::sync_step)
      .def(
          "command",
          [](ControllerCore& c, double now) {
            bool active;
            Vec3 cmd;
            c.command(now, active, cmd);
            return std::make_tuple(active, cmd[0], cmd[1], cmd[2]);
          },
          "now"_a)
      .def("finish", &ControllerCore::finish)
      .def("status",
           [](const ControllerCore& c) {
             hil::Values v;
             c.status(v);
             return std::vector<double>(v.begin(), v.begin() + dbc::MESSAGES[dbc::CTRL_STATUS::INDEX].n_signals);
           })
      .def("record_raw", &record_raw, "seq"_a = 0)
      .def_prop_ro("refused", [](const ControllerCore& c) { return c.record().refused; })
      .def_prop_ro("state", [](const ControllerCore& c) { return static_cast<int>(c.state()); })
      .def_prop_ro("latched", &ControllerCore::latched)
      .def_prop_ro("console_enable", [](const ControllerCore& c) { return c.requests().enable; })
      .def_prop_ro("estop", [](const ControllerCore& c) { return c.requests().estop(); })
      .def_prop_ro("rejected_total", &ControllerCore::rejected_total)
      .def_rw("overruns", &ControllerCore::overruns)
      .def_prop_ro("shoulder_V", [](const ControllerCore& c) { return Vec3(c.shoulder_V()); })
      .def_prop_ro("q", [](const ControllerCore& c) { return Vec3(c.q()); })
      .def(
          "latest",
          [](const ControllerCore& c, int msg) -> nb::object {
            if (msg < 0 || msg >= dbc::N_MESSAGES || !c.has_latest(msg)) return nb::none();
            const auto& v = c.latest(msg);
            return nb::cast(std::vector<double>(v.begin(), v.begin() + dbc::MESSAGES[msg].n_signals));
          },
          "msg"_a)
      .def("goal_blocker", &ControllerCore::goal_blocker, "now"_a)
      .def("target_blocker", &ControllerCore::target_blocker, "target_V"_a)
      .def(
          "start_line",
          [](ControllerCore& c, const Vec3& target, double now, double duration, int profile, int move_id) {
            c.start_line(target, now, duration, static_cast<Profile>(profile), move_id);
          },
          "target_V"_a, "now"_a, "duration"_a, "profile"_a, "move_id"_a)
      .def("remote_disable", &ControllerCore::remote_disable)
      .def("remote_enable_edge", &ControllerCore::remote_enable_edge)
      // the estimator and the observer, for the equality tests
      .def_prop_ro("has_estimator", [](ControllerCore& c) { return c.estimator() != nullptr; })
      .def_prop_rw(
          "est_x", [](ControllerCore& c) { return VecN(c.estimator()->x); },
          [](ControllerCore& c, const VecN& x) { c.estimator()->x = x; })
      .def_prop_rw(
          "est_P", [](ControllerCore& c) { return MatN(c.estimator()->P); },
          [](ControllerCore& c, const MatN& P) { c.estimator()->P = P; })
      .def_prop_ro("est_F", [](ControllerCore& c) { return MatN(c.estimator()->F); })
      .def_prop_ro("est_B", [](ControllerCore& c) { return MatN6(c.estimator()->B); })
      .def_prop_ro("est_Q", [](ControllerCore& c) { return MatN(c.estimator()->Q); })
      .def_prop_ro("est_inputs",
                   [](ControllerCore& c) {
                     const VehicleEstimator* e = c.estimator();
                     return std::make_tuple(Mat6(e->last_M()), Mat6(e->last_K()), Mat63(e->last_W()),
                                            Vec6(e->last_g_arm()), Vec6(e->last_u()));
                   })
      .def("est_update_inclinometer",
           [](ControllerCore& c, double p, double r, double now) { return c.estimator()->update_inclinometer(p, r, now); })
      .def("est_update_ultrasonic",
           [](ControllerCore& c, double rng, double now) { return c.estimator()->update_ultrasonic(rng, now); })
      .def("est_update_arm_force", [](ControllerCore& c, const Vec3& d_tau, const Mat3& J_T,
                                      double now) { return c.estimator()->update_arm_force(d_tau, J_T, now); })
      .def("est_track",
           [](ControllerCore& c, const std::string& name) {
             VehicleEstimator* e = c.estimator();
             const SensorTrack& t = name == "incl" ? e->incl : name == "usnd" ? e->usnd : e->arm;
             return std::make_tuple(t.accepted, t.gated, t.gated_in_row, t.resets, t.last_nis, t.nis_sum);
           })
      .def_prop_ro("obs_qd", [](ControllerCore& c) { return Vec3(c.observer().qd()); })
      .def_prop_ro("obs_a_d", [](ControllerCore& c) { return Vec3(c.observer().a_d()); });
}
