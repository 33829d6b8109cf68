// Pinocchio's algorithms for the compiled cores (mirrors hil/model/model.py). Every call passes Eigen::Ref
// arguments so that it links the instantiations inside the pin wheel's libpinocchio_default instead of
// instantiating the templates here again (PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION: 33 s instead of 110 s).
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/math.hpp>

#include "hil/model/pin.hpp"

namespace hil {
namespace {
using CRef = Eigen::Ref<const Eigen::VectorXd>;
}

PinModel::PinModel(const std::string& serialized) : p_(std::make_unique<Impl>(PinModelIO::load(serialized))) {
  p_->data.M.setZero();
}
PinModel::~PinModel() = default;

int PinModel::nq() const { return p_->model.nq; }
int PinModel::nv() const { return p_->model.nv; }
int PinModel::njoints() const { return p_->model.njoints; }
int PinModel::frame_id(const std::string& name) const {
  return p_->model.existFrame(name) ? static_cast<int>(p_->model.getFrameId(name)) : -1;
}
int PinModel::joint_id(const std::string& name) const {
  return p_->model.existJointName(name) ? static_cast<int>(p_->model.getJointId(name)) : -1;
}
int PinModel::frame_parent_joint(int frame) const {
  return static_cast<int>(p_->model.frames[static_cast<size_t>(frame)].parentJoint);
}
VecX PinModel::neutral() const { return pinocchio::neutral(p_->model); }
VecX PinModel::lower_limits() const { return p_->model.lowerPositionLimit; }
VecX PinModel::upper_limits() const { return p_->model.upperPositionLimit; }
Vec3 PinModel::gravity() const { return p_->model.gravity.linear(); }
double PinModel::total_mass() const {
  double m = 0.0;
  for (int i = 1; i < p_->model.njoints; ++i) m += p_->model.inertias[static_cast<size_t>(i)].mass();
  return m;
}

const VecX& PinModel::aba(const VecX& q, const VecX& v, const VecX& tau) {
  return pinocchio::aba(p_->model, p_->data, CRef(q), CRef(v), CRef(tau), pinocchio::Convention::LOCAL);
}

const VecX& PinModel::aba(const VecX& q, const VecX& v, const VecX& tau, int joint, const Vec6& f_local) {
  thread_local std::vector<pinocchio::Force> fext;
  fext.assign(static_cast<size_t>(p_->model.njoints), pinocchio::Force::Zero());
  fext[static_cast<size_t>(joint)] = pinocchio::Force(f_local);
  return pinocchio::aba(p_->model, p_->data, CRef(q), CRef(v), CRef(tau), fext, pinocchio::Convention::LOCAL);
}

const MatX& PinModel::crba(const VecX& q) {
  MatX& M = p_->data.M;
  pinocchio::crba(p_->model, p_->data, CRef(q), pinocchio::Convention::LOCAL);
  M.triangularView<Eigen::StrictlyLower>() = M.transpose().triangularView<Eigen::StrictlyLower>();
  return M;
}

const VecX& PinModel::nle(const VecX& q, const VecX& v) {
  return pinocchio::nonLinearEffects(p_->model, p_->data, CRef(q), CRef(v));
}

const VecX& PinModel::gravity_torques(const VecX& q) {
  return pinocchio::computeGeneralizedGravity(p_->model, p_->data, CRef(q));
}

Vec3 PinModel::com(const VecX& q) { return pinocchio::centerOfMass(p_->model, p_->data, CRef(q), false); }

void PinModel::forward_kinematics(const VecX& q) {
  pinocchio::framesForwardKinematics(p_->model, p_->data, CRef(q));
}

void PinModel::forward_kinematics(const VecX& q, const VecX& v) {
  pinocchio::forwardKinematics(p_->model, p_->data, CRef(q), CRef(v));
  pinocchio::updateFramePlacements(p_->model, p_->data);
}

Vec3 PinModel::frame_translation(int frame) { return p_->data.oMf[static_cast<size_t>(frame)].translation(); }
Mat3 PinModel::frame_rotation(int frame) { return p_->data.oMf[static_cast<size_t>(frame)].rotation(); }
Vec3 PinModel::frame_linear_velocity_world(int frame) {
  return pinocchio::getFrameVelocity(p_->model, p_->data, static_cast<pinocchio::FrameIndex>(frame),
                                     pinocchio::LOCAL_WORLD_ALIGNED)
      .linear();
}
Vec3 PinModel::joint_translation(int joint) const {
  return p_->data.oMi[static_cast<size_t>(joint)].translation();
}

void PinModel::frame_jacobian(const VecX& q, int frame, Mat6X& J) {
  J.setZero(6, p_->model.nv);
  Eigen::Ref<Mat6X> Jr(J);
  pinocchio::computeFrameJacobian(p_->model, p_->data, CRef(q), static_cast<pinocchio::FrameIndex>(frame),
                                  pinocchio::LOCAL_WORLD_ALIGNED, Jr);
}

Vec3 PinModel::update_frame_translation(int frame) {
  return pinocchio::updateFramePlacement(p_->model, p_->data, static_cast<pinocchio::FrameIndex>(frame))
      .translation();
}

VecX PinModel::integrate(const VecX& q, const VecX& v) const {
  VecX out(p_->model.nq);
  Eigen::Ref<VecX> o(out);
  pinocchio::integrate(p_->model, CRef(q), CRef(v), o);
  return out;
}

void PinModel::integrate_to(const VecX& q, const VecX& v, VecX& out) const {
  Eigen::Ref<VecX> o(out);
  pinocchio::integrate(p_->model, CRef(q), CRef(v), o);
}

Vec3 PinModel::matrix_to_rpy(const Mat3& R) { return pinocchio::rpy::matrixToRpy(R); }

}  // namespace hil
