// The controller's model with a one-entry cache per quantity (mirrors controller/model_cache.py and the parts of
// hil/model/model.py the controller calls): one cycle asks for r_e^V, J_fb, R_v and G at the same joint angles and
// attitude from several places; each is computed once. Keys are the exact argument bits, so a cached result is
// the computed one. Pinocchio itself is behind hil::PinModel (model.cpp).
#pragma once

#include <array>
#include <cstring>
#include <string>

#include "controller/config.hpp"
#include "hil/model/model.hpp"

namespace ctrl {

using Mat63 = Eigen::Matrix<double, 6, 3>;
using Vec9 = Eigen::Matrix<double, 9, 1>;
using Mat9 = Eigen::Matrix<double, 9, 9>;

constexpr double IK_MAX_STEP = 0.5;  // rad: the largest Gauss-Newton step of `ik` (a trust region)

// [a]x of eq. 4: skew(a) * b == a.cross(b)
inline Mat3 skew(const Vec3& a) {
  Mat3 S;
  S << 0.0, -a[2], a[1], a[2], 0.0, -a[0], -a[1], a[0], 0.0;
  return S;
}

// Rotation from the vehicle frame to the inertial frame (eq. 2-3): R = Rz(yaw) Ry(pitch) Rx(roll), in
// pinocchio::rpy::rpyToMatrix's own operations (so bit for bit pin.rpy.rpyToMatrix).
Mat3 R_v(const Vec3& rpy);

// numpy's float remainder (np.mod): the sign of the divisor.
double np_mod(double a, double b);

class CachedModel {
 public:
  explicit CachedModel(const std::string& serialized);

  hil::PinModel& pin() { return pm_; }
  int nv() const { return nv_; }
  double total_mass() const { return total_mass_; }
  const Vec3& lower() const { return lower_; }
  const Vec3& upper() const { return upper_; }
  const hil::VecX& neutral() const { return q0_; }

  struct Kin {
    Vec3 r = Vec3::Zero();    // r_e^V(q_m) of eq. 2
    Mat63 J = Mat63::Zero();  // J_fb(q_m) of eq. 3 and 6 (vehicle axes)
  };
  // (r_e^V, J_fb) at q_m: one computeFrameJacobian for both; two entries (the joint PD law alternates between
  // the measured joints and its inverse-kinematics setpoint)
  const Kin& kin(const Vec3& q_m);
  const Mat3& R(const Vec3& rpy);  // R_v(rpy), cached
  // G(v, q_m) of eq. 5 with the vehicle at the origin in attitude rpy (9), cached
  const Vec9& G_full(const Vec3& rpy, const Vec3& q_m);
  Vec3 G_arm(const Vec3& rpy, const Vec3& q_m) { return G_full(rpy, q_m).segment<3>(6); }
  // H(v, q_m) of eq. 5 (9 x 9, both triangles)
  Mat9 H(const Vec3& rpy, const Vec3& q_m);
  // the configuration q from a vehicle pose (position, roll-pitch-yaw) and the joints
  void q_full(const Vec3& r_v, const Vec3& rpy, const Vec3& q_m, hil::VecX& q);

  Vec3 shoulder_V();  // the shoulder joint (j2) in the vehicle frame: the origin of the task's coordinates
  double reach();     // shoulder axis to the end-effector with the arm stretched out (q_m = 0)
  // Joint angles putting the end-effector at target_V (vehicle frame), damped Gauss-Newton with a trust region
  // (MobileManipulator.ik); false when it did not converge.
  bool ik(const Vec3& target_V, const Vec3& q_seed, Vec3& q, double tol = 1e-10, int max_iter = 50);

 private:
  hil::PinModel pm_;
  int nv_, ee_, j2_;
  double total_mass_;
  Vec3 lower_, upper_;
  hil::VecX q0_, qk_, qG_, qH_;  // neutral; buffers of kin, G_full, H
  hil::Mat6X J_;
  std::array<Vec3, 2> kin_key_;
  std::array<Kin, 2> kin_val_;
  int kin_n_ = 0, kin_next_ = 0;
  Vec3 R_key_;
  Mat3 R_val_ = Mat3::Identity();
  bool R_have_ = false;
  Vec3 G_rpy_, G_q_;
  Vec9 G_val_ = Vec9::Zero();
  bool G_have_ = false;
};

// exact equality of the bits (the caches' keys: -0.0 and 0.0 differ, as bytes do)
template <typename A, typename B>
inline bool same_bits(const A& a, const B& b) {
  return std::memcmp(a.data(), b.data(), sizeof(double) * static_cast<size_t>(a.size())) == 0;
}

}  // namespace ctrl
