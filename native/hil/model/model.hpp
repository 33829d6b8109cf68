// The Pinocchio model of one program and the algorithms the compiled cores call (mirrors hil/model/model.py).
//
// Pinocchio's headers stay in model.cpp (its algorithms) and model_io.cpp (serialization): including them costs
// 15-30 s of compile time per translation unit, so every other file sees only Eigen through this header.
// The model itself is never built here: Python builds it from the URDF (hil.model.model, the one description of
// the robot) and hands over `pin.Model.saveToString()`, which loads bit for bit.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <memory>
#include <string>

namespace hil {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6 = Eigen::Matrix<double, 6, 6>;
using VecX = Eigen::VectorXd;
using MatX = Eigen::MatrixXd;
using Mat6X = Eigen::Matrix<double, 6, Eigen::Dynamic>;

class PinModel {
 public:
  explicit PinModel(const std::string& serialized);  // pin.Model.saveToString()
  ~PinModel();
  PinModel(const PinModel&) = delete;
  PinModel& operator=(const PinModel&) = delete;

  int nq() const;
  int nv() const;
  int njoints() const;
  int frame_id(const std::string& name) const;  // -1: no such frame
  int joint_id(const std::string& name) const;  // -1: no such joint
  int frame_parent_joint(int frame) const;
  VecX neutral() const;
  VecX lower_limits() const;
  VecX upper_limits() const;
  Vec3 gravity() const;  // model.gravity.linear
  double total_mass() const;

  // Forward dynamics (ABA, eq. 5 solved for q_ddot), with an optional external force on one joint's body,
  // expressed in that joint's local frame (the suspension's wrench on the vehicle).
  const VecX& aba(const VecX& q, const VecX& v, const VecX& tau);
  const VecX& aba(const VecX& q, const VecX& v, const VecX& tau, int joint, const Vec6& f_local);
  // The joint-space inertia H (crba, the upper triangle, mirrored here: the whole matrix).
  const MatX& crba(const VecX& q);
  const VecX& nle(const VecX& q, const VecX& v);  // C(q, v) v + G(q)
  const VecX& gravity_torques(const VecX& q);  // G(q)
  Vec3 com(const VecX& q);  // centre of mass (world frame)
  // Kinematics: after `forward_kinematics(q)` (placements) or `(q, v)` (and velocities), frame by frame.
  void forward_kinematics(const VecX& q);
  void forward_kinematics(const VecX& q, const VecX& v);
  Vec3 frame_translation(int frame);
  Mat3 frame_rotation(int frame);
  Vec3 frame_linear_velocity_world(int frame);  // LOCAL_WORLD_ALIGNED, after forward_kinematics(q, v)
  Vec3 joint_translation(int joint) const;  // after forward_kinematics
  // The frame Jacobian in LOCAL_WORLD_ALIGNED axes (6 x nv), kinematics included.
  void frame_jacobian(const VecX& q, int frame, Mat6X& J);
  // updateFramePlacement: the frame's placement from its parent joint's (after a kinematics pass such as
  // frame_jacobian), as the controller's CachedModel.kin reads r_e^V next to J_fb.
  Vec3 update_frame_translation(int frame);
  VecX integrate(const VecX& q, const VecX& v) const;  // q (+) v on the configuration manifold
  // q (+) v into `out` (sized nq): no allocation, for the plant's RK4 (five per step)
  void integrate_to(const VecX& q, const VecX& v, VecX& out) const;
  // pinocchio::rpy::matrixToRpy: (roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll), as pin.rpy.matrixToRpy
  static Vec3 matrix_to_rpy(const Mat3& R);

 private:
  struct Impl;
  std::unique_ptr<Impl> p_;
  friend struct PinModelIO;
};

}  // namespace hil
