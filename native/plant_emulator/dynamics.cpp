// The plant's RK4 step (mirrors plant_emulator/dynamics.py; see dynamics.hpp).
#include "plant_emulator/dynamics.hpp"

namespace plant {

PlantDynamics::PlantDynamics(const PlantParams& p)
    : model_(std::make_unique<hil::PinModel>(p.model)), hyd_(p), dt_(p.dt), root_(p.root_joint) {
  if (!p.reduced_model.empty()) reduced_ = std::make_unique<hil::PinModel>(p.reduced_model);
  const size_t n = p.preload.size();
  for (size_t i = 0; i < n; ++i) susp_.corners.emplace_back(p.corners[3 * i], p.corners[3 * i + 1], p.corners[3 * i + 2]);
  susp_.preload = p.preload;
  for (int i = 0; i < 3; ++i) {
    susp_.K[i] = p.stiffness[i];
    susp_.C[i] = p.damping[i];
  }
  const int nq = model_->nq(), nv = model_->nv();
  qs_ = VecX::Zero(nq);
  vs_ = VecX::Zero(nv);
  tau_full_ = VecX::Zero(nv);
  inc_ = VecX::Zero(nv);
  q3_ = VecX::Zero(3);
  v3_ = VecX::Zero(3);
  t3_ = VecX::Zero(3);
  for (auto& row : S_)
    for (double& x : row) x = 0.0;
}

void PlantDynamics::stage(const VecX& q, double* s, const Vec3& demand, bool locked, const Vec3& q_lock,
                          bool first) {
  const double qm[3] = {q[7], q[8], q[9]};
  const double qd[3] = {s[6], s[7], s[8]};
  const double tau[3] = {s[9], s[10], s[11]};
  const bool damped = damping_on;
  double tj[3];
  if (locked) {
    for (int i = 0; i < 3; ++i) tj[i] = hyd_.k_lock[i] * (q_lock[i] - qm[i]);
    if (damped)
      for (int i = 0; i < 3; ++i) tj[i] = tj[i] - hyd_.c_lock[i] * qd[i];
  } else if (actuators_on) {
    for (int i = 0; i < 3; ++i) tj[i] = tau[i];
  } else {
    for (double& x : tj) x = 0.0;
  }
  if (damped)
    for (int i = 0; i < 3; ++i) tj[i] = tj[i] - hyd_.V[i] * qd[i];
  if (first) last_joint_torque = Vec3(tj[0], tj[1], tj[2]);
  if (reduced_) {
    for (int i = 0; i < 3; ++i) {
      q3_[i] = q[7 + i];
      v3_[i] = s[6 + i];
      t3_[i] = tj[i];
    }
    const VecX& a = reduced_->aba(q3_, v3_, t3_);
    for (int i = 12; i < 18; ++i) s[i] = 0.0;
    for (int i = 0; i < 3; ++i) s[18 + i] = a[i];
  } else {
    for (int i = 0; i < 9; ++i) vs_[i] = s[i];
    const hil::Vec6 f = susp_.wrench_free_flyer(q.data(), s, damped);
    for (int i = 0; i < 3; ++i) tau_full_[6 + i] = tj[i];
    const VecX& a = model_->aba(q, vs_, tau_full_, root_, f);
    for (int i = 0; i < 9; ++i) s[12 + i] = a[i];
  }
  for (int i = 0; i < 3; ++i) s[21 + i] = (demand[i] - tau[i]) * hyd_.inv_lag[i];
}

void PlantDynamics::step(PlantState& st, const Vec3& demand) {
  const double h = dt_, h2 = dt_ / 2, h6 = dt_ / 6;
  double (*S)[24] = S_;
  double w0[12];
  for (int i = 0; i < 9; ++i) w0[i] = S[0][i] = st.v[i];
  for (int i = 0; i < 3; ++i) w0[9 + i] = S[0][9 + i] = st.tau[i];
  const bool locked = st.locked;
  const Vec3 q_lock = st.q_lock;
  const VecX& q = st.q;
  stage(q, S[0], demand, locked, q_lock, true);
  for (int i = 0; i < 12; ++i) S[1][i] = w0[i] + S[0][12 + i] * h2;
  for (int i = 0; i < 9; ++i) inc_[i] = S[0][i] * h2;
  model_->integrate_to(q, inc_, qs_);
  stage(qs_, S[1], demand, locked, q_lock, false);
  for (int i = 0; i < 12; ++i) S[2][i] = w0[i] + S[1][12 + i] * h2;
  for (int i = 0; i < 9; ++i) inc_[i] = S[1][i] * h2;
  model_->integrate_to(q, inc_, qs_);
  stage(qs_, S[2], demand, locked, q_lock, false);
  for (int i = 0; i < 12; ++i) S[3][i] = w0[i] + S[2][12 + i] * h;
  for (int i = 0; i < 9; ++i) inc_[i] = S[2][i] * h;
  model_->integrate_to(q, inc_, qs_);
  stage(qs_, S[3], demand, locked, q_lock, false);
  double inc[24];
  for (int i = 0; i < 24; ++i) inc[i] = (S[0][i] + 2 * S[1][i] + 2 * S[2][i] + S[3][i]) * h6;
  for (int i = 0; i < 9; ++i) inc_[i] = inc[i];
  model_->integrate_to(q, inc_, qs_);
  st.q = qs_;  // same size: a copy, no allocation
  for (int i = 0; i < 9; ++i) st.v[i] = w0[i] + inc[12 + i];
  for (int i = 0; i < 3; ++i) st.tau[i] = w0[9 + i] + inc[21 + i];
  for (int i = 0; i < 9; ++i) st.a[i] = inc[12 + i] / h;
  st.t += h;
}

void PlantDynamics::set_locked(PlantState& st, bool locked) const {
  if (locked == st.locked) return;
  const Vec3 q_m(st.q[7], st.q[8], st.q[9]), qd_m(st.v[6], st.v[7], st.v[8]);
  if (locked)
    st.q_lock = hyd_.lock_reference(q_m, st.tau);
  else
    st.tau = hyd_.lock_torque(st.q_lock, q_m, qd_m);
  st.locked = locked;
}

}  // namespace plant
