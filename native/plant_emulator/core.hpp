// The plant's pure step (mirrors plant_emulator/core.py): frames due out, received frames in, ground truth
// recorded. No sockets, no clock, no allocation per step, no exceptions in the cycle.
//
// One step k of the plant:
//   sample()   the frames due at t_k, in bus order (operator, inclinometer, ultrasonic, status, bench truth,
//              encoders last, then BENCH_SYNC in lockstep), as physical values (hil::Values, DBC signal order);
//   receive_*  each frame (or rejection) the valve unit got meanwhile;
//   advance()  valve-unit decision (watchdog, e-stop, authentication), hydraulics, RK4 from t_k to t_k+1.
#pragma once

#include "hil/codec.hpp"
#include "plant_emulator/dynamics.hpp"
#include "plant_emulator/faults.hpp"
#include "plant_emulator/operator.hpp"
#include "plant_emulator/sensors.hpp"
#include "plant_emulator/truth.hpp"
#include "plant_emulator/valve_unit.hpp"

namespace plant {

struct Outgoing {  // a frame due now
  int msg = -1;    // dbc message index
  double corrupt_probability = 0.0;  // chance that the wire flips one bit of this frame
  hil::Values values{};
};
constexpr int MAX_OUT = 16;  // frames a step can send: operator 2, sensors 3, status 1, bench 6, sync 1

// the generators of plant_emulator.core.PlantCore, in its order of SeedSequence.spawn
enum Stream : int { RNG_ENCODERS = 0, RNG_INCLINOMETER, RNG_ULTRASONIC, RNG_WIRE, N_STREAMS };

class PlantCore {
 public:
  explicit PlantCore(const PlantParams& p);

  double t() const { return static_cast<double>(step_index) * dt; }
  int sample(bool lockstep, Outgoing* out);  // returns how many of out[0..MAX_OUT) it filled
  void receive_frame(int msg, const hil::Values& values);
  void receive_rejection(int msg, hil::Reason reason);  // msg -1: not a frame of the DBC
  void lockstep_timeout();  // this step goes on without the controller's command
  void advance();

  const double dt;
  long step_index = 0;
  long lockstep_timeouts = 0;
  long overruns = 0;
  double ctrl_state = -1.0;
  Draws draws[N_STREAMS];  // topped up from the Python side's numpy Generators before a step
  PlantDynamics dyn;
  PlantState state;
  ValveUnit valves;
  TruthRecorder truth;
  // what the frames and the truth share, of the current state (`_observe`)
  Vec3 ee, ee_vel, rpy, veh_vel, veh_rate;
  Mat3 R;

 private:
  void observe();
  void add(Outgoing* out, int& n, int msg, int target, double t) const;

  FaultSchedule faults_;
  Encoders encoders_;
  Inclinometer incl_;
  Ultrasonic usnd_;
  bool has_operator_;
  ScriptedOperator operator_;
  int bench_mask_;
  long period_status_;
  double bench_lo_[18], bench_hi_[18];
  int ee_frame_;
  bool timeout_this_step_ = false;
  bool timeout_unreported_ = false;  // a step went on without the command since the last PLANT_STATUS
};

}  // namespace plant
