// plant_emulator._native: the compiled plant cycle (PlantCore in C++) for plant_emulator/compiled.py.
//
// Only this package's own types are bound here (each module links its own copy of hil_native). Random numbers
// come from the Python side's numpy Generators in blocks, topped up here before a step's sampling, so the cycle
// itself never calls into Python.
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "plant_emulator/core.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

constexpr size_t DRAW_BLOCK = 1024;  // random numbers per top-up
constexpr size_t DRAW_LOW = 64;      // top up below this many (a step draws at most 3 normals, 2 uniforms a frame)

// hil.codec.Reason's values, in the order of hil::Reason
const char* const REASONS[] = {"",
                               "bad_frame_type",
                               "unknown_id",
                               "not_consumed",
                               "wrong_dlc",
                               "bad_crc",
                               "bad_mac",
                               "unsynced",
                               "auth_locked",
                               "no_key",
                               "counter_repeated",
                               "counter_jump",
                               "out_of_range",
                               "decode_error"};
static_assert(sizeof(REASONS) / sizeof(REASONS[0]) == static_cast<size_t>(hil::Reason::N_REASONS));

hil::Reason reason_of(const std::string& name) {
  for (size_t i = 1; i < static_cast<size_t>(hil::Reason::N_REASONS); ++i)
    if (name == REASONS[i]) return static_cast<hil::Reason>(i);
  throw nb::value_error(("no rejection reason " + name).c_str());
}

using Rows = nb::ndarray<nb::numpy, double, nb::ndim<2>>;

// The core with its random streams: numpy Generators (None where a stream is never drawn from).
class NativeCore {
 public:
  NativeCore(const plant::PlantParams& p, const std::vector<nb::object>& generators) : core(p) {
    if (generators.size() != plant::N_STREAMS) throw nb::value_error("one generator (or None) per stream");
    for (int s = 0; s < plant::N_STREAMS; ++s) gens_[s] = generators[static_cast<size_t>(s)];
  }

  // Before a step's sampling: refill every stream that runs low (Python, about once per 300 steps).
  void top_up() {
    for (int s = 0; s < plant::N_STREAMS; ++s) {
      if (gens_[s].is_none() || core.draws[s].left() >= DRAW_LOW) continue;
      nb::object block = gens_[s].attr(s == plant::RNG_WIRE ? "random" : "standard_normal")(DRAW_BLOCK);
      auto a = nb::cast<nb::ndarray<const double, nb::ndim<1>, nb::c_contig>>(block);
      core.draws[s].top_up(a.data(), a.shape(0));
    }
  }
  void check() const {
    for (const plant::Draws& d : core.draws)
      if (d.exhausted) throw std::runtime_error("plant: a random stream ran dry (no Generator given for it)");
  }

  // The frames due now as (message index, physical values in DBC signal order, corrupt probability).
  nb::list sample_values(bool lockstep) {
    top_up();
    const int n = core.sample(lockstep, out_);
    check();
    nb::list res;
    for (int i = 0; i < n; ++i) {
      const plant::Outgoing& o = out_[i];
      nb::list vals;
      for (int j = 0; j < dbc::MESSAGES[o.msg].n_signals; ++j) vals.append(o.values[static_cast<size_t>(j)]);
      res.append(nb::make_tuple(o.msg, vals, o.corrupt_probability));
    }
    return res;
  }
  void receive_values(int msg, const std::vector<double>& values) {
    if (msg < 0 || msg >= dbc::N_MESSAGES || static_cast<int>(values.size()) != dbc::MESSAGES[msg].n_signals)
      throw nb::value_error("receive_values: a message index and one value per signal");
    hil::Values v{};
    std::memcpy(v.data(), values.data(), values.size() * sizeof(double));
    core.receive_frame(msg, v);
  }
  // The rows recorded since the last call, (n, TRUTH_WIDTH); the core forgets them (keeping its storage).
  Rows take_truth() {
    const std::vector<double>& rows = core.truth.pending();
    auto* data = new double[rows.size()];
    std::memcpy(data, rows.data(), rows.size() * sizeof(double));
    nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
    const size_t shape[2] = {rows.size() / plant::TRUTH_WIDTH, plant::TRUTH_WIDTH};
    core.truth.clear_pending();
    return Rows(data, 2, shape, owner);
  }

  plant::PlantCore core;

 private:
  nb::object gens_[plant::N_STREAMS];
  plant::Outgoing out_[plant::MAX_OUT];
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
      .def_rw("bench_frames", &plant::PlantParams::bench_frames)
      .def_rw("faults", &plant::PlantParams::faults)
      .def_rw("has_operator", &plant::PlantParams::has_operator)
      .def_rw("heartbeat", &plant::PlantParams::heartbeat)
      .def_rw("events", &plant::PlantParams::events)
      .def_rw("watchdog_timeout", &plant::PlantParams::watchdog_timeout)
      .def_rw("auth_fail_limit", &plant::PlantParams::auth_fail_limit)
      .def_rw("auth_window", &plant::PlantParams::auth_window)
      .def_rw("estop_release_s", &plant::PlantParams::estop_release_s);

  nb::class_<NativeCore>(m, "PlantCore")
      .def(nb::init<const plant::PlantParams&, const std::vector<nb::object>&>(), "params"_a, "generators"_a)
      .def("sample_values", &NativeCore::sample_values, "lockstep"_a)
      .def("receive_values", &NativeCore::receive_values, "msg"_a, "values"_a)
      .def(
          "receive_rejection",
          [](NativeCore& c, int msg, const std::string& reason) { c.core.receive_rejection(msg, reason_of(reason)); },
          "msg"_a, "reason"_a, "A rejection of message `msg` (-1: an id not in the DBC) for `reason` (hil.codec.Reason)")
      .def("lockstep_timeout", [](NativeCore& c) { c.core.lockstep_timeout(); })
      .def("advance", [](NativeCore& c) { c.core.advance(); })
      .def("take_truth", &NativeCore::take_truth)
      .def_prop_ro("step_index", [](const NativeCore& c) { return c.core.step_index; })
      .def_prop_ro("t", [](const NativeCore& c) { return c.core.t(); })
      .def_prop_ro("truth_n", [](const NativeCore& c) { return c.core.truth.n(); })
      .def_prop_ro("lockstep_timeouts", [](const NativeCore& c) { return c.core.lockstep_timeouts; })
      .def_prop_rw(
          "overruns", [](const NativeCore& c) { return c.core.overruns; },
          [](NativeCore& c, long n) { c.core.overruns = n; })
      .def_prop_ro("valve_rejected", [](const NativeCore& c) { return c.core.valves.rejected; })
      .def_prop_ro("ctrl_state", [](const NativeCore& c) { return c.core.ctrl_state; })
      .def_prop_ro("q", [](const NativeCore& c) { return hil::VecX(c.core.state.q); })
      .def_prop_ro("v", [](const NativeCore& c) { return hil::VecX(c.core.state.v); })
      .def_prop_ro("tau", [](const NativeCore& c) { return hil::Vec3(c.core.state.tau); })
      .def_prop_ro("locked", [](const NativeCore& c) { return c.core.state.locked; });
}
