// Rigid-body dynamics of the vehicle + arm (Pinocchio's ABA) with the suspension and the hydraulics; classical
// RK4 at the plant step on the configuration manifold (mirrors plant_emulator/dynamics.py, `PlantDynamics.step`,
// operation for operation: the two engines' states agree bit for bit).
#pragma once

#include <memory>

#include "hil/model/model.hpp"
#include "hil/model/suspension.hpp"
#include "plant_emulator/hydraulics.hpp"
#include "plant_emulator/params.hpp"

namespace plant {

using hil::VecX;

struct PlantState {
  VecX q;  // Pinocchio free-flyer configuration (10)
  VecX v;  // body twist of the vehicle, joint rates (9)
  Vec3 tau = Vec3::Zero();     // realised actuator torques, N m
  Vec3 q_lock = Vec3::Zero();  // lock reference of each joint (valid while `locked`)
  bool locked = true;
  double t = 0.0;
  VecX a;  // mean acceleration over the last step (9)
};

class PlantDynamics {
 public:
  explicit PlantDynamics(const PlantParams& p);

  // Advance by dt with the torque demand held constant (zero-order hold, as the CAN frame does).
  void step(PlantState& st, const Vec3& demand);
  // Close (or open) the load-holding valves without a torque jump.
  void set_locked(PlantState& st, bool locked) const;

  hil::PinModel& model() { return *model_; }
  const Hydraulics& hyd() const { return hyd_; }
  Vec3 last_joint_torque = Vec3::Zero();  // at the start of the last step (the truth's joint_torque)
  bool damping_on = true;
  bool actuators_on = true;

 private:
  // One RK4 stage on a row s = [v (9), tau (3) | a (9), tau rate (3)], as PlantDynamics._stage.
  void stage(const VecX& q, double* s, const Vec3& demand, bool locked, const Vec3& q_lock, bool first);

  std::unique_ptr<hil::PinModel> model_;
  std::unique_ptr<hil::PinModel> reduced_;  // the arm alone (vehicle held stationary), or null
  hil::Suspension susp_;
  Hydraulics hyd_;
  double dt_;
  int root_;
  // scratch, sized once: no allocation in the step
  double S_[4][24];
  VecX qs_, vs_, tau_full_, inc_, q3_, v3_, t3_;
};

}  // namespace plant
