// The controller's cached model (mirrors controller/model_cache.py and MobileManipulator's kinematics, G, H, ik).
#include "controller/model_cache.hpp"

#include <cmath>
#include <stdexcept>

namespace ctrl {

Mat3 R_v(const Vec3& rpy) {
  using AA = Eigen::AngleAxisd;
  return (AA(rpy[2], Vec3::UnitZ()) * AA(rpy[1], Vec3::UnitY()) * AA(rpy[0], Vec3::UnitX())).toRotationMatrix();
}

double np_mod(double a, double b) {  // numpy's npy_divmod, the remainder
  double mod = std::fmod(a, b);
  if (mod != 0.0) {
    if ((b < 0) != (mod < 0)) mod += b;
  } else {
    mod = std::copysign(0.0, b);
  }
  return mod;
}

CachedModel::CachedModel(const std::string& serialized) : pm_(serialized) {
  nv_ = pm_.nv();
  ee_ = pm_.frame_id("ee");
  j2_ = pm_.joint_id("j2");
  if (ee_ < 0 || j2_ < 0 || pm_.nq() != 10 || nv_ != 9)
    throw std::invalid_argument("the controller's model needs a free-flyer, joints j1..j3 and the frame 'ee'");
  total_mass_ = pm_.total_mass();
  q0_ = pm_.neutral();
  qk_ = qG_ = qH_ = q0_;
  lower_ = pm_.lower_limits().segment<3>(7);
  upper_ = pm_.upper_limits().segment<3>(7);
  J_.setZero(6, nv_);
}

const CachedModel::Kin& CachedModel::kin(const Vec3& q_m) {
  for (int i = 0; i < kin_n_; ++i)
    if (same_bits(kin_key_[i], q_m)) return kin_val_[i];
  const int slot = kin_next_;  // round robin on insertion: a full cache drops its oldest entry
  kin_next_ = 1 - kin_next_;
  if (kin_n_ < 2) ++kin_n_;
  qk_.segment<3>(7) = q_m;
  pm_.frame_jacobian(qk_, ee_, J_);
  Kin& k = kin_val_[slot];
  k.r = pm_.update_frame_translation(ee_);
  k.J = J_.middleCols<3>(6);
  kin_key_[slot] = q_m;
  return k;
}

const Mat3& CachedModel::R(const Vec3& rpy) {
  if (!R_have_ || !same_bits(R_key_, rpy)) {
    R_val_ = R_v(rpy);
    R_key_ = rpy;
    R_have_ = true;
  }
  return R_val_;
}

const Vec9& CachedModel::G_full(const Vec3& rpy, const Vec3& q_m) {
  if (!G_have_ || !same_bits(G_rpy_, rpy) || !same_bits(G_q_, q_m)) {
    const Eigen::Quaterniond quat(R(rpy));
    qG_.segment<4>(3) = quat.coeffs();
    qG_.segment<3>(7) = q_m;
    G_val_ = pm_.gravity_torques(qG_);
    G_rpy_ = rpy;
    G_q_ = q_m;
    G_have_ = true;
  }
  return G_val_;
}

void CachedModel::q_full(const Vec3& r_v, const Vec3& rpy, const Vec3& q_m, hil::VecX& q) {
  q = q0_;
  q.segment<3>(0) = r_v;
  const Eigen::Quaterniond quat(R(rpy));
  q.segment<4>(3) = quat.coeffs();
  q.segment<3>(7) = q_m;
}

Mat9 CachedModel::H(const Vec3& rpy, const Vec3& q_m) {
  q_full(Vec3::Zero(), rpy, q_m, qH_);
  return pm_.crba(qH_);
}

Vec3 CachedModel::shoulder_V() {
  pm_.forward_kinematics(q0_);
  return pm_.joint_translation(j2_);
}

double CachedModel::reach() {
  const Vec3 d = kin(Vec3::Zero()).r - shoulder_V();
  return std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
}

bool CachedModel::ik(const Vec3& target_V, const Vec3& q_seed, Vec3& q, double tol, int max_iter) {
  q = q_seed;
  for (int it = 0; it < max_iter; ++it) {
    const Kin& k = kin(q);
    const Vec3 err = target_V - k.r;
    if (err.dot(err) < tol * tol) return true;
    const Mat3 J = k.J.topRows<3>();
    const Mat3 A = J.transpose() * J + 1e-9 * Mat3::Identity();
    Vec3 step = A.partialPivLu().solve(J.transpose() * err);
    const double n2 = step.dot(step);
    if (n2 > IK_MAX_STEP * IK_MAX_STEP) step = step * (IK_MAX_STEP / std::sqrt(n2));
    q = q + step;
    if (std::max({std::abs(q[0]), std::abs(q[1]), std::abs(q[2])}) > M_PI)
      for (int i = 0; i < 3; ++i) q[i] = np_mod(q[i] + M_PI, 2.0 * M_PI) - M_PI;
  }
  return false;
}

}  // namespace ctrl
