// What the compiled plant is built from: hil.config.plant.PlantConfig, flattened by plant_emulator/compiled.py.
//
// The Python side keeps everything that is set-up rather than cycle: the model built from the URDF (handed
// over as pin.Model.saveToString()), the initial joints (IK), the equilibrium (gravity, suspension preloads by
// least squares, lock references) and the reduced model of a locked vehicle. The constants the Python modules
// derive from the configuration (periods, filter gains, limits) are derived here the same way.
#pragma once

#include <string>
#include <vector>

namespace plant {

// hil.config.plant.FaultKind / FaultTarget, in the order of their Literal arguments
enum FaultKind : int { DROPOUT = 0, STUCK, BIAS_STEP, NOISE_BURST, CORRUPT, SILENCE, N_KINDS };
enum FaultTarget : int { ENCODERS = 0, INCLINOMETER, ULTRASONIC, BENCH, PLANT_STATUS, BUS, N_TARGETS };

struct FaultParams {
  int kind = 0;
  int target = 0;
  double start = 0.0;
  double duration = 0.0;
  double magnitude = 0.0;
};

struct SensorParams {  // EncoderConfig, InclinometerConfig, UltrasonicConfig
  double rate_hz = 1000.0;
  double noise = 0.0;
  std::vector<double> bias;      // one per component (encoders 3, inclinometer 2, ultrasonic 1)
  int latency_steps = 0;
  std::vector<double> position;  // mounting point, vehicle frame (inclinometer, ultrasonic)
  double cutoff_hz = 20.0;       // inclinometer
  double ground_clearance = 0.5;  // ultrasonic
};

struct OperatorEvent {  // hil.config.plant.OperatorEvent; -1: the field is left out (unchanged)
  double t = 0.0;
  int enable = -1;
  int fault_reset = -1;
  int law = -1;      // plant_emulator.operator.LAWS
  int sensing = -1;  // plant_emulator.operator.SENSING
  int move_id = -1;
  int estop = -1;
};

struct PlantParams {
  std::string model;          // pin.Model.saveToString() of hil.model.model.build_pinocchio_model
  std::string reduced_model;  // the arm alone (pin.buildReducedModel) when lock_vehicle, else empty
  int ee_frame = -1;
  int root_joint = 1;
  double dt = 0.001;
  double gravity = 9.81;
  // suspension (preloads solved by the Python side)
  std::vector<double> corners;  // 3 per corner
  std::vector<double> stiffness, damping, preload;
  // hydraulics
  std::vector<double> rated_torque, lag, friction, lock_stiffness, lock_damping;
  double deadband = 0.3;
  // the equilibrium (PlantDynamics.equilibrium) and the start pose
  std::vector<double> q0, tau0, q_lock0, q_m0;
  // sensors
  SensorParams encoders, inclinometer, ultrasonic;
  int bench_mask = 0x3F;  // bit i: BENCH_MSGS[i] is sent (SensorsConfig.bench_selection)
  std::vector<FaultParams> faults;
  // the scripted operator console
  bool has_operator = false;
  bool heartbeat = true;
  std::vector<OperatorEvent> events;
  // the valve unit
  double watchdog_timeout = 0.020;
  int auth_fail_limit = 3;
  double auth_window = 1.0;
  double estop_release_s = 0.040;  // hil.contract.ESTOP_RELEASE_S
};

}  // namespace plant
