// The controller's linear model of the vehicle on its suspension, driven by the arm (mirrors
// controller/vehicle_model.py and, for its construction, hil.model.suspension.vehicle_linearisation):
//
//     M(q_m) delta_ddot + C delta_dot + K delta = u(q_m, qd_m, qdd_m) + E d
//
// M is the vehicle block of H (eq. 5) with the arm at q_m; K and C linearise the controller's own copy of the
// suspension force law with gravity; u is the generalized force of the arm's weight and motion on the vehicle
// relative to the reference load the preloads carry; d are unmodelled static loads on z, roll and pitch.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "controller/config.hpp"
#include "controller/model_cache.hpp"

namespace ctrl {

using Mat63 = Eigen::Matrix<double, 6, 3>;
constexpr int NMASS = 4;  // the learnt mass parameters: upper arm, forearm scale errors, payload kg, turret scale
using Vec4 = Eigen::Matrix<double, NMASS, 1>;
using Mat64 = Eigen::Matrix<double, 6, NMASS>;
using Mat34 = Eigen::Matrix<double, 3, NMASS>;
using Mat94 = Eigen::Matrix<double, 9, NMASS>;

// hil.model.suspension.vehicle_linearisation: K, C of the six vehicle coordinates at the equilibrium with the arm
// locked at q_m (central differences of suspension wrench - gravity) and the reference gravity load G_ref the
// preloads (solved here) carry. Throws std::invalid_argument when the suspension cannot carry the load.
void vehicle_linearisation(CachedModel& mm, const SuspensionConfig& susp, const Vec3& q_m, Mat6& K, Mat6& C,
                           Vec6& G_ref, double eps = 1e-6);

// the mass parameters' shape models, parsed once (the engine's construction) for every VehicleModel built later
using ShapeModels = std::vector<std::shared_ptr<hil::PinModel>>;
ShapeModels parse_shape_models(const std::vector<std::string>& mass_models);

class VehicleModel {
 public:
  // G_body: the vehicle body's own weight on its coordinates (pose-free; computed by the Python side from a
  // copy of the model without the arm's inertias, as VehicleModel.G_body)
  // mass_models: controller.vehicle_model.mass_shape_models (one mass each), parse_shape_models of their
  // pin.Model.saveToString()
  VehicleModel(CachedModel& mm, const SuspensionConfig& susp, const Vec3& q_ref, const Vec6& G_body,
               ShapeModels mass_models);

  Mat6 gravity_stiffness(const Vec3& q_m);  // -d(gravity wrench)/d(delta) with the arm at q_m (closed form)
  const Mat6& stiffness(const Vec3& q_m);  // K of the vehicle coordinates with the arm at q_m
  // H (9x9) and C + G (9) with the vehicle at the reference and at rest; H_mm^-1 too unless held
  void arm_dynamics(const Vec3& q_m, const Vec3& qd_m, bool inverse);
  const Mat9& H() const { return H_; }
  const Vec9& nle() const { return nle_; }
  // S (9 x 4): the generalized force of each mass parameter's weight on the vehicle (rows 0-5) and the joints
  // (rows 6-8) with the arm at q_m (VehicleModel.mass_shapes)
  const Mat94& mass_shapes(const Vec3& q_m);
  // effective vehicle inertia, the arm's generalized force on the vehicle and the map W of the mass parameters
  // onto the vehicle, for an arm driven by `tau_net` (nullptr: held rigid by its valves)
  void reaction(const Mat9& H, const Vec9& nle, const Vec3& q_m, const Vec3* tau_net, Mat6& M_eff, Vec6& u,
                Mat64& W);
  // the uncertainty of the arm's inertial torque per joint (VehicleModel.inertial_torque_sigma)
  static Vec3 inertial_torque_sigma(const Mat3& H_mm, const Mat3& J, const Vec3& qdd, double rel, double payload) {
    return (H_mm * qdd).cwiseAbs() * rel + (J.transpose() * (J * qdd)).cwiseAbs() * payload;
  }
  // how uncertain the arm's reaction on the vehicle is (1 sigma per coordinate), after `reaction` at this pose
  Vec6 reaction_sigma(const Mat9& H, const Vec9& nle, const Vec3& q_m, const Vec3& qdd, double rel, double payload);
  Vec6 u_static(const Vec3& q_m);  // the arm's gravity load at rest relative to the reference load
  const Vec6& arm_weight(const Vec3& q_m);  // the arm's weight on the vehicle coordinates (what eps scales)
  Vec6 static_deflection(const Vec3& q_m);  // K(q_m) delta = u_static(q_m)

  Mat6 C = Mat6::Zero(), K_rest = Mat6::Zero(), K = Mat6::Zero();
  Eigen::Matrix<double, 6, 3> E = Eigen::Matrix<double, 6, 3>::Zero();
  Vec6 G_ref = Vec6::Zero(), G_body = Vec6::Zero();
  Mat3 H_mm_inv = Mat3::Identity();  // of the last arm_dynamics

 private:
  CachedModel& mm_;
  Mat3 K_g_lin_;
  hil::VecX q_, v_;
  Mat9 H_ = Mat9::Zero();
  Vec9 nle_ = Vec9::Zero();
  Vec3 K_key_, g_key_, W_key_;
  bool K_have_ = false, g_have_ = false, W_have_ = false;
  Vec6 g_arm_ = Vec6::Zero();
  Mat63 W_rigid_ = Mat63::Zero();
  ShapeModels shape_models_;
  Mat94 S_ = Mat94::Zero();
  Vec3 S_key_;
  bool S_have_ = false;
};

}  // namespace ctrl
