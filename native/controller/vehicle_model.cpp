// The controller's vehicle model (mirrors controller/vehicle_model.py; its construction mirrors
// hil.model.suspension.vehicle_linearisation and the corner force law of hil.model.suspension.Suspension).
#include "controller/vehicle_model.hpp"

#include <Eigen/LU>
#include <Eigen/QR>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include "hil/model/suspension.hpp"

namespace ctrl {
namespace {

// Suspension.solve_preloads: the least-norm vertical corner loads that balance the vehicle rows of G
std::vector<double> solve_preloads(const SuspensionConfig& s, const Vec6& G) {
  const int n = static_cast<int>(s.corners.size());
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(6, n);
  for (int i = 0; i < n; ++i) {
    A(2, i) = 1.0;
    A(3, i) = s.corners[static_cast<size_t>(i)][1];
    A(4, i) = -s.corners[static_cast<size_t>(i)][0];
  }
  const Eigen::VectorXd sol = A.completeOrthogonalDecomposition().solve(G);
  const Eigen::VectorXd residual = A * sol - G;
  if (residual.cwiseAbs().maxCoeff() > 1e-6 * std::max(1.0, G.cwiseAbs().maxCoeff())) {
    std::ostringstream m;
    m << "suspension preloads cannot balance the static load (residual " << residual.transpose() << ")";
    throw std::invalid_argument(m.str());
  }
  if ((sol.array() <= 0.0).any()) {
    std::ostringstream m;
    m << "a corner would need a negative (tensile) preload: " << sol.transpose() << " N";
    throw std::invalid_argument(m.str());
  }
  return std::vector<double>(sol.data(), sol.data() + n);
}

}  // namespace

void vehicle_linearisation(CachedModel& mm, const SuspensionConfig& susp, const Vec3& q_m, Mat6& K, Mat6& C,
                           Vec6& G_ref, double eps) {
  hil::PinModel& pm = mm.pin();
  hil::VecX q0;
  mm.q_full(Vec3::Zero(), Vec3::Zero(), q_m, q0);
  G_ref = pm.gravity_torques(q0).head<6>();
  const std::vector<double> preload = solve_preloads(susp, G_ref);
  auto gen_force = [&](const hil::VecX& q, const Vec6& v6) -> Vec6 {
    const Mat3 R = Eigen::Map<const Eigen::Quaterniond>(q.data() + 3).toRotationMatrix();
    const Vec6 w = hil::corner_wrench(susp.corners, preload, susp.stiffness, susp.damping, R, q.head<3>(),
                                       v6.head<3>(), v6.tail<3>());  // Suspension._wrench
    return w - pm.gravity_torques(q).head<6>();
  };
  const int nv = mm.nv();
  for (int j = 0; j < 6; ++j) {
    hil::VecX dq = hil::VecX::Zero(nv);
    dq[j] = eps;
    const Vec6 plus = gen_force(pm.integrate(q0, dq), Vec6::Zero());
    const Vec6 minus = gen_force(pm.integrate(q0, -dq), Vec6::Zero());
    K.col(j) = (-(plus - minus)).array() / (2 * eps);
    Vec6 dv = Vec6::Zero();
    dv[j] = eps;
    const Vec6 cp = gen_force(q0, dv), cm = gen_force(q0, -dv);
    C.col(j) = (-(cp - cm)).array() / (2 * eps);
  }
}

ShapeModels parse_shape_models(const std::vector<std::string>& mass_models) {
  ShapeModels out;
  for (const std::string& s : mass_models) out.push_back(std::make_shared<hil::PinModel>(s));
  return out;
}

VehicleModel::VehicleModel(CachedModel& mm, const SuspensionConfig& susp, const Vec3& q_ref, const Vec6& G_body_,
                           ShapeModels mass_models)
    : G_body(G_body_), mm_(mm), shape_models_(std::move(mass_models)) {
  if (shape_models_.size() != static_cast<size_t>(NMASS))
    throw std::invalid_argument("mass_models: one model per mass parameter");
  Mat6 K_ref;
  vehicle_linearisation(mm, susp, q_ref, K_ref, C, G_ref);
  const Vec3 g = mm.pin().gravity();
  K_g_lin_ = -mm.total_mass() * skew(g);
  mm.q_full(Vec3::Zero(), Vec3::Zero(), q_ref, q_);
  K_rest = K_ref - gravity_stiffness(q_ref);
  K = K_ref;
  E(2, 0) = E(3, 1) = E(4, 2) = 1.0;  // z, roll, pitch rows carry the disturbance states
  v_ = hil::VecX::Zero(mm.nv());
}

Mat6 VehicleModel::gravity_stiffness(const Vec3& q_m) {
  q_.segment<3>(7) = q_m;
  const Vec3 c = mm_.pin().com(q_);
  Mat6 Kg = Mat6::Zero();
  Kg.block<3, 3>(0, 3) = K_g_lin_;
  Kg.block<3, 3>(3, 3) = skew(c) * K_g_lin_;
  return Kg;
}

const Mat6& VehicleModel::stiffness(const Vec3& q_m) {
  if (!K_have_ || !same_bits(K_key_, q_m)) {
    K = K_rest + gravity_stiffness(q_m);
    K_key_ = q_m;
    K_have_ = true;
  }
  return K;
}

void VehicleModel::arm_dynamics(const Vec3& q_m, const Vec3& qd_m, bool inverse) {
  q_.segment<3>(7) = q_m;
  v_.segment<3>(6) = qd_m;
  H_ = mm_.pin().crba(q_);
  nle_ = mm_.pin().nle(q_, v_);
  if (inverse) H_mm_inv = H_.block<3, 3>(6, 6).inverse();
}

const Mat94& VehicleModel::mass_shapes(const Vec3& q_m) {
  if (!S_have_ || !same_bits(S_key_, q_m)) {
    q_.segment<3>(7) = q_m;
    for (int k = 0; k < NMASS; ++k) S_.col(k) = -shape_models_[k]->gravity_torques(q_).head<9>();
    S_key_ = q_m;
    S_have_ = true;
  }
  return S_;
}

void VehicleModel::reaction(const Mat9& H, const Vec9& nle, const Vec3& q_m, const Vec3* tau_net, Mat6& M_eff,
                            Vec6& u, Mat64& W) {
  const auto H_vv = H.block<6, 6>(0, 0);
  const auto H_vm = H.block<6, 3>(0, 6);
  const CachedModel::Kin& k = mm_.kin(q_m);
  if (!W_have_ || !same_bits(W_key_, k.r)) {  // [I; [r_e]x] changes only with the pose
    W_rigid_.topRows<3>().setIdentity();
    W_rigid_.bottomRows<3>() = skew(k.r);
    W_key_ = k.r;
    W_have_ = true;
  }
  const Mat94& S = mass_shapes(q_m);
  if (tau_net == nullptr) {
    M_eff = H_vv;
    u = G_ref - nle.head<6>();
    W = S.topRows<6>();
    return;
  }
  Eigen::Matrix<double, 3, 7 + NMASS> rhs;  // [H_mv, tau_net - (C+G)_m, S_m], with the H_mm^-1 of arm_dynamics
  rhs.leftCols<6>() = H_vm.transpose();
  rhs.col(6) = *tau_net - nle.segment<3>(6);
  rhs.rightCols<NMASS>() = S.bottomRows<3>();
  const Eigen::Matrix<double, 3, 7 + NMASS> X = H_mm_inv * rhs;
  M_eff = H_vv - H_vm * X.leftCols<6>();
  u = G_ref - nle.head<6>() - H_vm * X.col(6);
  W = S.topRows<6>() - H_vm * X.rightCols<NMASS>();
}

Vec6 VehicleModel::reaction_sigma(const Mat9& H, const Vec9& nle, const Vec3& q_m, const Vec3& qdd, double rel,
                                  double payload) {
  const Vec6 inertial = nle.head<6>() - G_body + arm_weight(q_m) + H.block<6, 3>(0, 6) * qdd;
  const Vec3 a_e = mm_.kin(q_m).J.topRows<3>() * qdd;
  const Vec6 f = W_rigid_ * a_e;
  return inertial.cwiseAbs() * rel + f.cwiseAbs() * payload;
}

Vec6 VehicleModel::u_static(const Vec3& q_m) {
  q_.segment<3>(7) = q_m;
  return G_ref - mm_.pin().gravity_torques(q_).head<6>();
}

const Vec6& VehicleModel::arm_weight(const Vec3& q_m) {
  if (!g_have_ || !same_bits(g_key_, q_m)) {  // a held arm repeats its encoder counts: so does its weight
    q_.segment<3>(7) = q_m;
    g_arm_ = G_body - mm_.pin().gravity_torques(q_).head<6>();
    g_key_ = q_m;
    g_have_ = true;
  }
  return g_arm_;
}

Vec6 VehicleModel::static_deflection(const Vec3& q_m) {
  const Mat6 Kq = stiffness(q_m);
  const Vec6 u = u_static(q_m);
  return Kq.partialPivLu().solve(u);
}

}  // namespace ctrl
