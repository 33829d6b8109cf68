// The vehicle estimator (mirrors controller/estimator.py; filterpy's predict and update in kf_predict/kf_update).
#include "controller/estimator.hpp"

#include <Eigen/LU>
#include <algorithm>
#include <array>
#include <cmath>

namespace ctrl {

// filterpy's predict, P = F P F^T + Q: the rows of F that are rows of the identity (the random walks, the
// constant eps) copy their rows and columns of P exactly, so only the others are multiplied out (14 of 21 here).
// Each product's row (column) is the sum over k, in order from k = 0, of F(i, k) times a row (column) of P: the
// summation Eigen's blocked product (n x 21 by 21 x 21, built for SSE2 without FMA) does for every element, so the
// same bits (checked element by element against it on random matrices of every n from 2 to 21; n = 1 is a
// matrix-vector product, summed otherwise: it stays Eigen's), without the product's packing (a quarter of the
// in-process lockstep's time was these two products). Each sum is one vector of 21 (P's columns are contiguous:
// P^T's for the first product), -ffp-contract=off keeping every multiply and add rounded as Eigen's were.
void kf_predict(VecN& x, MatN& P, const MatN& F, const MatN& Q, const Vec6& u, const MatN6& B) {
  std::array<int, NX> rows;
  int n = 0;
  for (int i = 0; i < NX; ++i) {
    for (int j = 0; j < NX; ++j)
      if (F(i, j) != (i == j ? 1.0 : 0.0)) {  // (most rows differ at once: no scan of all 21)
        rows[static_cast<size_t>(n++)] = i;
        break;
      }
  }
  x = F * x + B * u;
  if (n < 2) {  // (Eigen's matrix-vector products, as before)
    using Rows = Eigen::Matrix<double, Eigen::Dynamic, NX, Eigen::RowMajor, NX, NX>;
    Rows Fr(n, NX);
    for (int k = 0; k < n; ++k) Fr.row(k) = F.row(rows[static_cast<size_t>(k)]);
    Rows FPr(n, NX);
    FPr.noalias() = Fr * P;
    MatN FP = P;
    for (int k = 0; k < n; ++k) FP.row(rows[static_cast<size_t>(k)]) = FPr.row(k);
    Eigen::Matrix<double, NX, Eigen::Dynamic, 0, NX, NX> FPFc(NX, n);
    FPFc.noalias() = FP * Fr.transpose();
    MatN FPF = FP;
    for (int k = 0; k < n; ++k) FPF.col(rows[static_cast<size_t>(k)]) = FPFc.col(k);
    P = FPF + Q;
    return;
  }
  const MatN Pt = P.transpose();
  MatN FP = P;  // F P: row i = sum_k F(i, k) P(k, :)
  for (int a = 0; a < n; ++a) {
    const int i = rows[static_cast<size_t>(a)];
    VecN acc = VecN::Zero();
    for (int k = 0; k < NX; ++k) acc += F(i, k) * Pt.col(k);
    FP.row(i) = acc.transpose();
  }
  P = FP + Q;  // (F P) F^T + Q: F P's columns but for the rows' own, column i = sum_k (F P)(:, k) F(i, k)
  for (int a = 0; a < n; ++a) {
    const int i = rows[static_cast<size_t>(a)];
    VecN acc = VecN::Zero();
    for (int k = 0; k < NX; ++k) acc += FP.col(k) * F(i, k);
    P.col(i) = acc + Q.col(i);
  }
}

// filterpy's KalmanFilter.update, the Joseph form (I - K H) P (I - K H)^T + K R K^T multiplied out as
// A - (A H^T) K^T + K R K^T with A = P - K (H P): the same matrix in n x 21 products instead of 21 x 21 ones.
template <int NZ>
void kf_update(VecN& x, MatN& P, const Eigen::Matrix<double, NZ, 1>& z, const Eigen::Matrix<double, NZ, NZ>& R,
               const Eigen::Matrix<double, NZ, NX>& H) {
  using MatNZ = Eigen::Matrix<double, NX, NZ>;
  const Eigen::Matrix<double, NZ, 1> y = z - H * x;
  const MatNZ PHT = P * H.transpose();
  const Eigen::Matrix<double, NZ, NZ> S = H * PHT + R;
  const Eigen::Matrix<double, NZ, NZ> SI = S.inverse();
  const MatNZ K = PHT * SI;
  x = x + K * y;
  MatN A = P;
  A.noalias() -= K * (H * P);
  const MatNZ AHT = A * H.transpose();
  P = A;
  P.noalias() -= AHT * K.transpose();
  P.noalias() += K * R * K.transpose();
}

template void kf_update<1>(VecN&, MatN&, const Eigen::Matrix<double, 1, 1>&, const Eigen::Matrix<double, 1, 1>&,
                           const Eigen::Matrix<double, 1, NX>&);
template void kf_update<2>(VecN&, MatN&, const Eigen::Matrix<double, 2, 1>&, const Eigen::Matrix<double, 2, 2>&,
                           const Eigen::Matrix<double, 2, NX>&);
template void kf_update<3>(VecN&, MatN&, const Eigen::Matrix<double, 3, 1>&, const Eigen::Matrix<double, 3, 3>&,
                           const Eigen::Matrix<double, 3, NX>&);

const char* health_name(Health h) {
  switch (h) {
    case Health::OK: return "OK";
    case Health::PREDICT_ONLY: return "PREDICT_ONLY";
    case Health::DEGRADED: return "DEGRADED";
    default: return "FAULT";
  }
}

VehicleEstimator::VehicleEstimator(const EstimatorConfig& cfg, const VehicleModel& model, double dt, double g,
                                   double incl_timeout, double usnd_timeout)
    : cfg_(cfg), dt_(dt) {
  VecN p0;
  p0.segment<6>(0).setConstant(0.01);
  p0.segment<6>(6).setConstant(0.01);
  p0.segment<3>(12).setConstant(500.0);
  p0.segment<2>(15).setConstant(0.01);
  p0[17] = p0[18] = p0[20] = std::max(cfg.mass_uncertainty, 1e-6);
  p0[PAYLOAD] = std::max(cfg.payload_uncertainty, 1e-6);
  P = p0.array().square().matrix().asDiagonal();
  P0_ = P;
  for (int i = 0; i < NMASS; ++i) P0_mass_[i] = P0_(MASS0 + i, MASS0 + i);
  corr_cycles_ = cfg.reaction_correlation / dt;
  for (int i = 0; i < 6; ++i) {
    const double sa2 = cfg.sigma_accel[i] * cfg.sigma_accel[i];
    Q(i, i) = sa2 * std::pow(dt, 3) / 3;
    Q(i, 6 + i) = Q(6 + i, i) = sa2 * std::pow(dt, 2) / 2;
    Q(6 + i, 6 + i) = sa2 * dt;
  }
  const double sd2 = cfg.sigma_disturbance * cfg.sigma_disturbance;
  for (int i = 0; i < 3; ++i) {
    Q(12 + i, 12 + i) = sd2 * dt;
  }
  Q(PAYLOAD, PAYLOAD) = (cfg.sigma_ee_force / g) * (cfg.sigma_ee_force / g) * dt;  // a payload may change
  R_force = Mat3::Identity() * (cfg.sigma_joint_torque * cfg.sigma_joint_torque);
  R_incl = Eigen::Matrix2d::Identity() * (cfg.sigma_inclinometer * cfg.sigma_inclinometer);
  R_usnd(0, 0) = cfg.sigma_ultrasonic * cfg.sigma_ultrasonic;
  const Vec3& ps = cfg.ultrasonic_position;
  H_usnd(0, 2) = 1.0;
  H_usnd(0, 3) = ps[1];
  H_usnd(0, 4) = -ps[0];
  const Vec3& pi = cfg.inclinometer_position;
  // a_sensor = delta_ddot[0:3] + alpha x p: pitch reading theta - a_x / g, roll reading phi + a_y / g
  Vec6 lin_x, lin_y;
  lin_x << 1.0, 0.0, 0.0, 0.0, pi[2], -pi[1];
  lin_y << 0.0, 1.0, 0.0, -pi[2], 0.0, pi[0];
  Eigen::Matrix<double, 2, 6> acc_sel;
  acc_sel.row(0) = (-lin_x / g).transpose();
  acc_sel.row(1) = (lin_y / g).transpose();
  Eigen::Matrix<double, 2, NX> T_tilt = Eigen::Matrix<double, 2, NX>::Zero();
  T_tilt(0, 4) = 1.0;
  T_tilt(1, 3) = 1.0;
  H_incl(0, Y0) = H_incl(1, Y0 + 1) = 1.0;
  incl_alpha = 1.0 - std::exp(-2.0 * M_PI * cfg.inclinometer_cutoff_hz * dt);
  const long lag = std::max(0L, static_cast<long>(std::nearbyint(cfg.ultrasonic_latency / dt)));
  usnd_hist_.assign(static_cast<size_t>(lag + 1), 0.0);
  arm.timeout = std::numeric_limits<double>::infinity();
  incl.timeout = incl_timeout;
  usnd.timeout = usnd_timeout;
  rhs_.block<6, 6>(0, 6) = -model.C;
  rhs_.block<6, 3>(0, 12) = model.E;
  for (int i = 0; i < 6; ++i) {
    pos_eye_(i, i) = 1.0;
    pos_eye_(i, 6 + i) = dt;  // rows of I + A dt
  }
  T_tilt_y_ = incl_alpha * T_tilt;  // and the filter's memory on its own states
  T_tilt_y_.block<2, 2>(0, Y0) += (1.0 - incl_alpha) * Eigen::Matrix2d::Identity();
  acc_sel_a_ = incl_alpha * acc_sel;
}

// F = I + A dt + A^2 dt^2 / 2 and B likewise, for the arm's current pose: A's position rows are [0 I 0], its
// velocity rows R = M^-1 [-K -C E 0 W], every other row zero but the sensor filter's (exact, below). Kept
// when the inputs repeat bit for bit (a still arm).
void VehicleEstimator::discretise_(const Mat6& M, const Mat6& K, const Mat64& W) {
  if (disc_have_ && same_bits(key_M_, M) && same_bits(key_K_, K) && same_bits(key_W_, W)) return;
  key_M_ = M;
  key_K_ = K;
  key_W_ = W;
  disc_have_ = true;
  Minv_ = M.inverse();
  const double dt = dt_, h = dt_ * dt_ / 2;
  rhs_.leftCols<6>() = -K;
  rhs_.block<6, NMASS>(0, MASS0) = W;  // the weights of the mass parameters on the vehicle
  R_.noalias() = Minv_ * rhs_;
  const Mat6 A_v = R_.middleCols<6>(6);
  F.topRows<6>() = R_ * h + pos_eye_;  // position rows: [I, I dt, 0] + R h
  Eigen::Matrix<double, 6, NX> AR;
  AR.noalias() = A_v * R_;
  F.middleRows<6>(6) = R_ * dt + AR * h;  // velocity rows: I + R dt + (A_v R + [0, A_p, 0]) h
  F.block<6, 6>(6, 6) += R_.leftCols<6>() * h + Mat6::Identity();
  B.topRows<6>() = Minv_ * h;
  B.middleRows<6>(6) = Minv_ * dt + (A_v * Minv_) * h;
  // y <- y + alpha (T x + D u - y): the sensor's filter of the reading (tilt + acceleration leak)
  F.middleRows<2>(Y0) = acc_sel_a_ * R_ + T_tilt_y_;
  B.middleRows<2>(Y0) = acc_sel_a_ * Minv_;
}

void VehicleEstimator::predict(const Mat6& M_eff, const Mat6& K, const Vec6& u, const Mat64& W, const Vec6* u_sigma) {
  discretise_(M_eff, K, W);
  u_ = u;
  if (u_sigma == nullptr) {
    kf_predict(x, P, F, Q, u, B);
  } else {  // VehicleEstimator._reaction_noise: Q + B diag(u_sigma^2) B^T x correlation cycles
    // (Bs Bs^T) corr + Q multiplied out on the rows of B that are not zero (14 of 21: the others add exact
    // zeros to Q), each sum in order over the 6 inputs as the blocked product summed it: the same bits, without
    // its packing
    const MatN6 Bs = B * u_sigma->asDiagonal();
    std::array<int, NX> rows;
    int n = 0;
    for (int i = 0; i < NX; ++i)
      if (!(Bs.row(i).array() == 0.0).all()) rows[static_cast<size_t>(n++)] = i;
    MatN Qe = Q;
    for (int a = 0; a < n; ++a)
      for (int b = a; b < n; ++b) {
        const int i = rows[static_cast<size_t>(a)], j = rows[static_cast<size_t>(b)];
        double acc = Bs(i, 0) * Bs(j, 0);
        for (int k = 1; k < 6; ++k) acc += Bs(i, k) * Bs(j, k);
        acc *= corr_cycles_;
        Qe(i, j) = acc + Q(i, j);
        Qe(j, i) = acc + Q(j, i);
      }
    kf_predict(x, P, F, Qe, u, B);
  }
  const double z = H_usnd.dot(x.transpose());
  const size_t cap = usnd_hist_.size();  // append to the deque(maxlen=cap)
  usnd_hist_[(hist_head_ + hist_n_) % cap] = z;
  if (hist_n_ < cap)
    ++hist_n_;
  else
    hist_head_ = (hist_head_ + 1) % cap;
  published_ = false;
}

void VehicleEstimator::reset() {
  x.setZero();
  P = P0_;
  hist_n_ = hist_head_ = 0;
  arm.gated_in_row = incl.gated_in_row = usnd.gated_in_row = 0;
  ok_since_set_ = false;
  published_ = false;
}

std::vector<double> VehicleEstimator::usnd_history() const {
  std::vector<double> h(hist_n_);
  for (size_t i = 0; i < hist_n_; ++i) h[i] = usnd_hist_[(hist_head_ + i) % usnd_hist_.size()];
  return h;
}

void VehicleEstimator::set_usnd_history(const std::vector<double>& h) {
  const size_t n = std::min(h.size(), usnd_hist_.size());
  hist_head_ = 0;
  hist_n_ = n;
  for (size_t i = 0; i < n; ++i) usnd_hist_[i] = h[h.size() - n + i];
}

Vec6 VehicleEstimator::vehicle_acceleration() const { return R_ * x + Minv_ * u_; }

template <int NZ>
bool VehicleEstimator::update_(SensorTrack& track, const Eigen::Matrix<double, NZ, 1>& y,
                               const Eigen::Matrix<double, NZ, NX>& H, const Eigen::Matrix<double, NZ, NZ>& R,
                               const Eigen::Matrix<double, NZ, 1>& z, double now, const int* observed,
                               int n_observed, const double* widen) {
  const Eigen::Matrix<double, NZ, NZ> S = H * P * H.transpose() + R;
  const double nis = y.dot(S.partialPivLu().solve(y));
  track.seen = true;
  track.t_last = now;
  track.last_nis = nis;
  if (nis > cfg_.gate[NZ]) {
    track.gated += 1;
    track.gated_in_row += 1;
    if (track.gated_in_row < cfg_.gate_reset_after || n_observed == 0) return false;
    // lost, not a bad sensor: widen what this sensor observes, then take the frame
    track.resets += 1;
    const double yy = y.dot(y);
    for (int i = 0; i < n_observed; ++i) P(observed[i], observed[i]) += widen == nullptr ? yy : widen[i];
  }
  track.gated_in_row = 0;
  kf_update<NZ>(x, P, z, R, H);
  track.accepted += 1;
  track.nis_sum += nis;
  published_ = false;
  return true;
}

bool VehicleEstimator::update_inclinometer(double pitch, double roll, double now) {
  // no widen-and-take for the inclinometer (estimator.py: it reads its own filter of the specific force; a lost
  // filter is the consistency monitor's to reset)
  const Eigen::Vector2d z(pitch, roll);
  const Eigen::Vector2d y = z - H_incl * x;
  return update_<2>(incl, y, H_incl, R_incl, z, now, nullptr, 0);
}

bool VehicleEstimator::update_arm_force(const Vec3& d_tau, const Mat34& S_m, double now, const Vec3* sigma_extra) {
  static constexpr int observed[] = {17, 18, 19, 20};
  Eigen::Matrix<double, 3, NX> H = Eigen::Matrix<double, 3, NX>::Zero();
  H.middleCols<NMASS>(MASS0) = S_m;
  Mat3 R = R_force;
  if (sigma_extra != nullptr) R.diagonal() += sigma_extra->cwiseProduct(*sigma_extra);
  const Vec3 y = d_tau - H * x;
  // lost: the mass parameters back to their prior uncertainty (relearnt), not widened by a torque
  return update_<3>(arm, y, H, R, d_tau, now, observed, NMASS, P0_mass_.data());
}

bool VehicleEstimator::update_ultrasonic(double rng, double now) {
  static constexpr int observed[] = {2, 3, 4};
  const double meas = rng - cfg_.ground_clearance;
  const double now_pred = (H_usnd * x)(0, 0);
  const double predicted_then = hist_n_ > 0 ? usnd_hist_[hist_head_] : now_pred;
  Eigen::Matrix<double, 1, 1> y, z;
  y(0, 0) = meas - predicted_then;
  z(0, 0) = now_pred + y(0, 0);  // same innovation, applied now
  return update_<1>(usnd, y, H_usnd, R_usnd, z, now, observed, 3);
}

const Estimate& VehicleEstimator::est() {
  if (!published_) {
    est_.delta = x.segment<6>(0);
    est_.delta_dot = x.segment<6>(6);
    est_.disturbance = x.segment<3>(12);
    est_.mass = x.segment<NMASS>(MASS0);
    est_.sigma = P.diagonal().cwiseMax(0.0).cwiseSqrt();
    published_ = true;
  }
  return est_;
}

bool VehicleEstimator::converged(double now) {
  if (health(now) != Health::OK) {
    ok_since_set_ = false;
    return false;
  }
  if (!ok_since_set_) {
    ok_since_ = now;
    ok_since_set_ = true;
  }
  return now - ok_since_ >= cfg_.enable_after;
}

Health VehicleEstimator::health(double now) const {
  const double worst = std::max(incl.age(now) - incl.timeout, usnd.age(now) - usnd.timeout);
  if (worst <= 0.0) return Health::OK;
  const double late = std::max(incl.age(now), usnd.age(now));
  if (late >= cfg_.fault_after) return Health::FAULT;
  if (late >= cfg_.degraded_after) return Health::DEGRADED;
  return Health::PREDICT_ONLY;
}

}  // namespace ctrl
