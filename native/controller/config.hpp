// The controller's configuration as the compiled core reads it (mirrors hil/config/controller.py). Filled once
// from the validated pydantic model by controller/compiled.py (`native_config`), never parsed here: the Python
// side stays the one place that validates configuration. Derived constants that need a library the core does
// not link (the chi-square gates of scipy, the DBC timeouts of the contract) are computed there too.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "dbc_table.hpp"
#include "hil/model/model.hpp"

namespace ctrl {

using hil::Mat3;
using hil::Mat6;
using hil::Vec3;
using hil::Vec6;

enum class Profile : int { ONE_MINUS_COS = 0, HALF_SINE = 1 };  // hil.trajectory.Profile

struct SuspensionConfig {  // hil.config.plant.SuspensionConfig: the controller's belief
  std::vector<Vec3> corners;
  Vec3 stiffness = Vec3::Zero();
  Vec3 damping = Vec3::Zero();
};

struct EstimatorConfig {
  SuspensionConfig suspension;
  Vec3 inclinometer_position = Vec3::Zero();
  double inclinometer_cutoff_hz = 20.0;
  Vec3 ultrasonic_position = Vec3::Zero();
  double ground_clearance = 0.5;
  double ultrasonic_latency = 0.020;
  double sigma_inclinometer = 3.0e-4;
  double sigma_ultrasonic = 1.5e-3;
  Vec6 sigma_accel = Vec6::Constant(0.01);
  double sigma_disturbance = 2.0;
  double mass_uncertainty = 0.3;
  double sigma_ee_force = 1.0;
  double sigma_joint_torque = 100.0;
  double arm_force_period = 0.01;
  double enable_after = 0.3;
  std::array<double, 4> gate{};  // chi2.ppf(gate_probability, n) for n = 1..3 (index n)
  int gate_reset_after = 5;
  double degraded_after = 0.2;
  double fault_after = 1.0;
  // the arm's reaction's uncertainty: process noise (controller.estimator._reaction_noise)
  double reaction_uncertainty = 0.3;
  double payload_uncertainty = 25.0;
  double reaction_correlation = 0.003;
  // consistency monitor (controller.consistency)
  int consistency_window = 20;
  double consistency_bound = 0.0;  // chi2.ppf(consistency_probability, 2 x window), computed by the Python side
  double consistency_persist = 0.6;
  double max_tilt_sigma = 0.02;
  int degrade_to = 3;  // Sensing: FIXED_BASE (3) or QUASI_STATIC (4)
};

struct JointPDConfig {
  double bandwidth_hz = 10.0;
  double zeta = 1.0;
  bool gravity_compensation = false;
  bool valve_lag_in_design = false;
};

struct JTConfig {
  Vec3 kp = Vec3::Constant(1.0e5);
  Vec3 kd = Vec3::Constant(3.0e3);
  bool gravity_compensation = true;
  bool mass_compensation = true;  // G with the estimator's learnt end-effector force (controller.mass_model)
};

struct ActuatorModelConfig {
  Vec3 rated_torque{1000.0, 3000.0, 1500.0};
  Vec3 lag = Vec3::Constant(0.005);
  Vec3 viscous_friction{30.0, 60.0, 40.0};
  double observer_bandwidth_hz = 10.0;  // hil.config.controller: a count through K_d below K_p's
};

struct LimitsConfig {
  Vec3 cmd_max = Vec3::Constant(100.0);
  double cmd_rate_max = 10000.0;
  double saturation_fault_after = 0.25;
  double max_tracking_error = 0.15;
  double joint_margin = 0.02;
};

struct MoveConfig {
  int id = 0;
  std::string name;
  Vec3 target = Vec3::Zero();
  double duration = 2.0;
  Profile profile = Profile::ONE_MINUS_COS;
};

struct ControllerConfig {
  double dt = 0.001;
  double max_rejected_per_s = 50.0;
  std::array<double, dbc::N_MESSAGES> timeouts{};  // s, per message index: timeout_factor x max(cycle, dt)
  double gravity = 9.81;                           // model.gravity
  EstimatorConfig estimator;
  JointPDConfig pd;
  JTConfig jt;
  ActuatorModelConfig actuators;
  LimitsConfig limits;
  std::vector<MoveConfig> moves;
  bool operator_heartbeat = true;
  bool plant_status_required = true;
  std::vector<std::string> mass_models;  // controller.vehicle_model.mass_shape_models, serialized (one mass each)
};

}  // namespace ctrl
