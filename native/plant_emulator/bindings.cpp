// plant_emulator._native: the compiled plant engine (codec + PlantCore in C++) for plant_emulator/compiled.py.
//
// Only this package's own types are bound here (each module links its own copy of hil_native). Random numbers
// come from the Python side's numpy Generators in blocks, topped up here before a step's sampling, so the cycle
// itself never calls into Python.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/function.h>
#include <nanobind/stl/map.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "hil/lockstep.hpp"
#include "hil/secoc.hpp"
#include "plant_emulator/engine.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

constexpr size_t DRAW_BLOCK = 1024;  // random numbers per top-up
constexpr size_t DRAW_LOW = 64;      // top up below this many (a step draws at most 3 normals, 2 uniforms a frame)
constexpr size_t RX_CHUNK = 64;      // received records copied out of the bytes object at a time

using Rows = nb::ndarray<nb::numpy, double, nb::ndim<2>>;

hil::CodecConfig codec_config(const std::vector<std::string>& nodes, const std::vector<std::string>& consumed,
                              const std::map<std::string, nb::bytes>& keys, bool require_auth,
                              int max_counter_delta, const std::string& node_label) {
  // as hil._native.Codec's constructor (hil.codec_compiled.CompiledCodec)
  hil::CodecConfig cfg;
  cfg.any_sender = nodes.empty();
  for (const auto& n : nodes) {
    int i = 0;
    while (i < dbc::N_NODES && n != dbc::NODE_NAMES[i]) ++i;
    if (i == dbc::N_NODES) throw nb::value_error(("no node " + n + " in the DBC").c_str());
    cfg.sender_nodes |= 1u << i;
  }
  for (const auto& c : consumed) {
    const int k = dbc::index_of_name(c.c_str());
    if (k < 0) throw nb::value_error(("no message " + c + " in the DBC").c_str());
    cfg.consumed |= 1u << k;
  }
  for (const auto& [name, key] : keys) cfg.keys[name] = std::string(key.c_str(), key.size());
  cfg.require_auth = require_auth;
  cfg.max_counter_delta = max_counter_delta;
  cfg.node_label = node_label;
  return cfg;
}

std::map<std::string, uint64_t> by_name(const std::array<uint64_t, dbc::N_MESSAGES>& counts) {
  std::map<std::string, uint64_t> out;
  for (int k = 0; k < dbc::N_MESSAGES; ++k)
    if (counts[k]) out[dbc::MESSAGES[k].name] = counts[k];
  return out;
}

// The engine with its random streams: numpy Generators (None where a stream is never drawn from).
class Engine {
 public:
  Engine(const plant::PlantParams& p, const std::vector<nb::object>& generators, hil::CodecConfig codec,
         hil::TripStore store)
      : e(p, std::move(codec), std::move(store)) {
    if (generators.size() != plant::N_STREAMS) throw nb::value_error("one generator (or None) per stream");
    for (int s = 0; s < plant::N_STREAMS; ++s) gens_[s] = generators[static_cast<size_t>(s)];
  }

  nb::bytes sample(bool lockstep) {
    top_up();
    const int n = e.sample(lockstep, out_);
    check();
    return nb::bytes(reinterpret_cast<const char*>(out_), static_cast<size_t>(n) * sizeof(hil::RawFrame));
  }
  uint32_t receive(const nb::bytes& frames) {
    const size_t size = frames.size();
    if (size % sizeof(hil::RawFrame) != 0) throw nb::value_error("receive: not a whole number of frame records");
    const char* data = frames.c_str();
    uint32_t accepted = 0;
    for (size_t done = 0, total = size / sizeof(hil::RawFrame); done < total;) {
      const size_t k = std::min(RX_CHUNK, total - done);
      std::memcpy(in_, data + done * sizeof(hil::RawFrame), k * sizeof(hil::RawFrame));
      accepted |= e.receive(in_, static_cast<int>(k));
      done += k;
    }
    return accepted;
  }
  nb::bytes cycle(const nb::bytes& frames, bool lockstep) {
    receive(frames);
    e.core.advance();
    return sample(lockstep);
  }
  // The rows recorded since the last call, (n, TRUTH_WIDTH); the core forgets them (keeping its storage).
  Rows take_truth() {
    const size_t n = e.core.truth.pending();
    auto* data = new double[std::max<size_t>(n, 1) * plant::TRUTH_WIDTH];
    e.core.truth.copy_pending(data);
    nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
    const size_t shape[2] = {n, plant::TRUTH_WIDTH};
    e.core.truth.clear_pending();
    return Rows(data, 2, shape, owner);
  }

  plant::PlantEngine e;

  // The in-process lockstep driver's port (hil/lockstep.hpp): the same calls as sample(True), cycle(frames,
  // True) and receive + advance, on records in place of bytes objects.
  nb::capsule lockstep_port() {
    auto* p = new hil::LockstepPort;
    p->self = this;
    p->sample = [](void* s, hil::RawFrame* out) {
      return guarded([&] { return static_cast<Engine*>(s)->sample_into(out); });
    };
    p->cycle = [](void* s, const hil::RawFrame* in, int n, hil::RawFrame* out) {
      return guarded([&] {
        Engine& self = *static_cast<Engine*>(s);
        self.e.receive(in, n);
        self.e.core.advance();
        return self.sample_into(out);
      });
    };
    p->finish = [](void* s, const hil::RawFrame* in, int n) {
      return guarded([&] {
        Engine& self = *static_cast<Engine*>(s);
        self.e.receive(in, n);
        self.e.core.advance();
        return 0;
      });
    };
    return nb::capsule(p, hil::PORT_CAPSULE, [](void* q) noexcept { delete static_cast<hil::LockstepPort*>(q); });
  }

 private:
  static_assert(plant::MAX_OUT <= hil::PORT_MAX_FRAMES, "a step's frames fit the lockstep driver's buffer");
  int sample_into(hil::RawFrame* out) {  // sample(lockstep=True) into `out`
    top_up();
    const int n = e.sample(true, out);
    check();
    return n;
  }
  // a port's call: C++ and Python errors become a Python exception set and -1 (hil/lockstep.hpp)
  template <class F>
  static int guarded(F&& f) noexcept {
    try {
      return f();
    } catch (nb::python_error& err) {
      err.restore();
    } catch (const std::exception& err) {
      PyErr_SetString(PyExc_RuntimeError, err.what());
    }
    return -1;
  }

  // Before a step's sampling: refill every stream that runs low (Python, about once per 300 steps).
  void top_up() {
    for (int s = 0; s < plant::N_STREAMS; ++s) {
      if (gens_[s].is_none() || e.core.draws[s].left() >= DRAW_LOW) continue;
      nb::object block = gens_[s].attr(s == plant::RNG_WIRE ? "random" : "standard_normal")(DRAW_BLOCK);
      auto a = nb::cast<nb::ndarray<const double, nb::ndim<1>, nb::c_contig>>(block);
      e.core.draws[s].top_up(a.data(), a.shape(0));
    }
  }
  void check() const {
    for (const plant::Draws& d : e.core.draws)
      if (d.exhausted) throw std::runtime_error("plant: a random stream ran dry (no Generator given for it)");
  }

  nb::object gens_[plant::N_STREAMS];
  hil::RawFrame out_[plant::MAX_OUT];
  hil::RawFrame in_[RX_CHUNK];
};

}  // namespace

NB_MODULE(_native, m) {
  m.doc() = "mobman-hil compiled plant: the whole PlantCore cycle (RK4 with Pinocchio's ABA, suspension, "
            "hydraulics, sensors, faults, scripted operator, valve unit, truth record)";
  m.attr("TRUTH_WIDTH") = plant::TRUTH_WIDTH;
  m.attr("MAX_OUT") = plant::MAX_OUT;
  m.def("message_names", []() {
    nb::list names;
    for (const dbc::MessageInfo& mi : dbc::MESSAGES) names.append(mi.name);
    return names;
  });

  nb::class_<plant::FaultParams>(m, "FaultParams")
      .def(nb::init<>())
      .def_rw("kind", &plant::FaultParams::kind)
      .def_rw("target", &plant::FaultParams::target)
      .def_rw("start", &plant::FaultParams::start)
      .def_rw("duration", &plant::FaultParams::duration)
      .def_rw("magnitude", &plant::FaultParams::magnitude);
  nb::class_<plant::SensorParams>(m, "SensorParams")
      .def(nb::init<>())
      .def_rw("rate_hz", &plant::SensorParams::rate_hz)
      .def_rw("noise", &plant::SensorParams::noise)
      .def_rw("bias", &plant::SensorParams::bias)
      .def_rw("latency_steps", &plant::SensorParams::latency_steps)
      .def_rw("position", &plant::SensorParams::position)
      .def_rw("cutoff_hz", &plant::SensorParams::cutoff_hz)
      .def_rw("ground_clearance", &plant::SensorParams::ground_clearance);
  nb::class_<plant::OperatorEvent>(m, "OperatorEvent")
      .def(nb::init<>())
      .def_rw("t", &plant::OperatorEvent::t)
      .def_rw("enable", &plant::OperatorEvent::enable)
      .def_rw("fault_reset", &plant::OperatorEvent::fault_reset)
      .def_rw("law", &plant::OperatorEvent::law)
      .def_rw("sensing", &plant::OperatorEvent::sensing)
      .def_rw("move_id", &plant::OperatorEvent::move_id)
      .def_rw("estop", &plant::OperatorEvent::estop);
  nb::class_<plant::PlantParams>(m, "PlantParams")
      .def(nb::init<>())
      .def_rw("model", &plant::PlantParams::model)
      .def_rw("reduced_model", &plant::PlantParams::reduced_model)
      .def_rw("ee_frame", &plant::PlantParams::ee_frame)
      .def_rw("root_joint", &plant::PlantParams::root_joint)
      .def_rw("dt", &plant::PlantParams::dt)
      .def_rw("gravity", &plant::PlantParams::gravity)
      .def_rw("corners", &plant::PlantParams::corners)
      .def_rw("stiffness", &plant::PlantParams::stiffness)
      .def_rw("damping", &plant::PlantParams::damping)
      .def_rw("preload", &plant::PlantParams::preload)
      .def_rw("rated_torque", &plant::PlantParams::rated_torque)
      .def_rw("lag", &plant::PlantParams::lag)
      .def_rw("friction", &plant::PlantParams::friction)
      .def_rw("lock_stiffness", &plant::PlantParams::lock_stiffness)
      .def_rw("lock_damping", &plant::PlantParams::lock_damping)
      .def_rw("deadband", &plant::PlantParams::deadband)
      .def_rw("q0", &plant::PlantParams::q0)
      .def_rw("tau0", &plant::PlantParams::tau0)
      .def_rw("q_lock0", &plant::PlantParams::q_lock0)
      .def_rw("q_m0", &plant::PlantParams::q_m0)
      .def_rw("encoders", &plant::PlantParams::encoders)
      .def_rw("inclinometer", &plant::PlantParams::inclinometer)
      .def_rw("ultrasonic", &plant::PlantParams::ultrasonic)
      .def_rw("bench_mask", &plant::PlantParams::bench_mask)
      .def_rw("faults", &plant::PlantParams::faults)
      .def_rw("has_operator", &plant::PlantParams::has_operator)
      .def_rw("heartbeat", &plant::PlantParams::heartbeat)
      .def_rw("events", &plant::PlantParams::events)
      .def_rw("watchdog_timeout", &plant::PlantParams::watchdog_timeout)
      .def_rw("auth_fail_limit", &plant::PlantParams::auth_fail_limit)
      .def_rw("auth_window", &plant::PlantParams::auth_window)
      .def_rw("estop_release_s", &plant::PlantParams::estop_release_s);

  nb::class_<Engine>(m, "PlantEngine")
      .def(
          "__init__",
          [](Engine* self, const plant::PlantParams& p, const std::vector<nb::object>& generators,
             const std::vector<std::string>& nodes, const std::vector<std::string>& consumed,
             const std::map<std::string, nb::bytes>& keys, bool require_auth, int max_counter_delta,
             const std::string& node_label, hil::TripGet trip_get, hil::TripSet trip_set) {
            new (self) Engine(p, generators,
                              codec_config(nodes, consumed, keys, require_auth, max_counter_delta, node_label),
                              hil::TripStore{std::move(trip_get), std::move(trip_set)});
          },
          "params"_a, "generators"_a, "nodes"_a, "consumed"_a, "keys"_a, "require_auth"_a, "max_counter_delta"_a,
          "node_label"_a, "trip_get"_a, "trip_set"_a)
      .def("sample", &Engine::sample, "lockstep"_a,
           "The frames due now as hil.frames records (encoded, MAC'd, corrupted under a corrupt fault).")
      .def("receive", &Engine::receive, "frames"_a,
           "Received hil.frames records through the plant's codec to the valve unit; returns the bits "
           "(1 << message index) of the messages accepted.")
      .def("cycle", &Engine::cycle, "frames"_a, "lockstep"_a, "receive(frames), advance(), sample(lockstep).")
      .def("lockstep_port", &Engine::lockstep_port,
           "This engine's port for hil._native.lockstep (the in-process driver; valid while the engine lives).")
      .def("lockstep_timeout", [](Engine& c) { c.e.core.lockstep_timeout(); })
      .def("advance", [](Engine& c) { c.e.core.advance(); })
      .def("take_truth", &Engine::take_truth)
      .def(
          "reserve_truth", [](Engine& c, size_t rows) { c.e.core.truth.reserve(rows); }, "rows"_a,
          "Room for `rows` more truth rows made now (a run of known length: no allocation while it steps).")
      .def_prop_ro("step_index", [](const Engine& c) { return c.e.core.step_index; })
      .def_prop_ro("t", [](const Engine& c) { return c.e.core.t(); })
      .def_prop_ro("truth_n", [](const Engine& c) { return c.e.core.truth.n(); })
      .def_prop_ro("lockstep_timeouts", [](const Engine& c) { return c.e.core.lockstep_timeouts; })
      .def_prop_rw(
          "overruns", [](const Engine& c) { return c.e.core.overruns; },
          [](Engine& c, long n) { c.e.core.overruns = n; })
      .def_prop_ro("valve_rejected", [](const Engine& c) { return c.e.core.valves.rejected; })
      .def_prop_ro("ctrl_state", [](const Engine& c) { return c.e.core.ctrl_state; })
      .def_prop_ro("q", [](const Engine& c) { return hil::VecX(c.e.core.state.q); })
      .def_prop_ro("v", [](const Engine& c) { return hil::VecX(c.e.core.state.v); })
      .def_prop_ro("tau", [](const Engine& c) { return hil::Vec3(c.e.core.state.tau); })
      .def_prop_ro("locked", [](const Engine& c) { return c.e.core.state.locked; })
      // the plant's codec, as hil.codec.Codec's counters
      .def("codec_stats", [](const Engine& c) { return c.e.codec.stats(); })
      .def("codec_accepted", [](const Engine& c) { return by_name(c.e.codec.accepted()); })
      .def("codec_lost", [](const Engine& c) { return by_name(c.e.codec.lost()); })
      .def("codec_auth_state", [](const Engine& c) {
        nb::dict out;
        for (const auto& [name, a] : c.e.codec.auth_state()) {
          nb::dict d;
          d["synced"] = a.synced, d["attack"] = a.attack, d["attacks"] = a.attacks;
          d["failures"] = a.failures, d["trip"] = a.trip;
          out[name.c_str()] = d;
        }
        return out;
      });
}
