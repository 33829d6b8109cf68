// Kalman filter of the vehicle's motion on its suspension, multirate, gated (mirrors controller/estimator.py;
// the same function boundaries and names, so changes to the reference can be mirrored one for one).
//
// State (21): delta (6, vehicle pose about the reference), delta_dot (6), d (3: unmodelled static loads on z,
// roll, pitch), y (2: the inclinometer's internally filtered pitch and roll), theta (4: the mass parameters of
// VehicleModel::mass_shapes: upper arm, forearm scale errors, payload kg, turret scale error). Process model: the linearised
// suspension of VehicleModel driven by the arm's reaction u. Measurements: inclinometer (tilt of the specific
// force through its own first-order filter), ultrasonic (z + tilt x lever, one latency late), the joint
// observer's torque discrepancy (S_m theta). Each gated by its Mahalanobis distance; a sensor that is late gives
// predict-only, then degraded, then fault.
//
// The filter's equations are filterpy's (`predict` and `KalmanFilter.update`, Joseph form): kf_predict and
// kf_update below, equality-tested against filterpy on random states, covariances and measurements.
#pragma once

#include <limits>
#include <vector>

#include "controller/config.hpp"
#include "controller/vehicle_model.hpp"

namespace ctrl {

constexpr int NX = 21;
constexpr int Y0 = 15;   // inclinometer filter states (2)
constexpr int MASS0 = 17;    // the mass parameters theta (NMASS = 4)
constexpr int PAYLOAD = 19;  // ... the payload at the end-effector (kg) among them
using VecN = Eigen::Matrix<double, NX, 1>;
using MatN = Eigen::Matrix<double, NX, NX>;
using MatN6 = Eigen::Matrix<double, NX, 6>;

// filterpy.kalman.predict(x, P, F, Q, u, B): x = F x + B u, P = F P F^T + Q
void kf_predict(VecN& x, MatN& P, const MatN& F, const MatN& Q, const Vec6& u, const MatN6& B);
// filterpy's KalmanFilter.update(z, R, H): y = z - H x, S = H P H^T + R, K = P H^T S^-1, x += K y,
// P = (I - K H) P (I - K H)^T + K R K^T
template <int NZ>
void kf_update(VecN& x, MatN& P, const Eigen::Matrix<double, NZ, 1>& z, const Eigen::Matrix<double, NZ, NZ>& R,
               const Eigen::Matrix<double, NZ, NX>& H);

enum class Health : int { OK = 0, PREDICT_ONLY = 1, DEGRADED = 2, FAULT = 3 };
const char* health_name(Health h);

// Arrival and innovation statistics of one sensor.
struct SensorTrack {
  double timeout = std::numeric_limits<double>::infinity();
  bool seen = false;  // t_last is not None
  double t_last = 0.0;
  long accepted = 0, gated = 0;
  double last_nis = 0.0, nis_sum = 0.0;
  int gated_in_row = 0;
  long resets = 0;
  double age(double now) const { return seen ? now - t_last : std::numeric_limits<double>::infinity(); }
};

struct Estimate {
  Vec6 delta = Vec6::Zero(), delta_dot = Vec6::Zero();
  Vec3 disturbance = Vec3::Zero();
  Vec4 mass = Vec4::Zero();
  VecN sigma = VecN::Zero();
};

class VehicleEstimator {
 public:
  VehicleEstimator(const EstimatorConfig& cfg, const VehicleModel& model, double dt, double g, double incl_timeout,
                   double usnd_timeout);

  // One cycle of the process model with this cycle's inertia, stiffness, arm reaction and the map W of the mass
  // parameters onto the vehicle (VehicleModel::reaction).
  // (u_sigma: how uncertain u is, 1 sigma per coordinate: the process noise it adds; nullptr: none)
  void predict(const Mat6& M_eff, const Mat6& K, const Vec6& u, const Mat64& W, const Vec6* u_sigma = nullptr);
  void reset();  // back to the prior (a diverged filter, controller.consistency)
  Vec6 vehicle_acceleration() const;  // delta_ddot the process model gives for the estimate and input

  bool update_inclinometer(double pitch, double roll, double now);  // false when the gate rejected it
  // d_tau = S_m theta within sigma_joint_torque and, per joint, sigma_extra (VehicleModel::inertial_torque_sigma)
  bool update_arm_force(const Vec3& d_tau, const Mat34& S_m, double now, const Vec3* sigma_extra = nullptr);
  bool update_ultrasonic(double rng, double now);

  const Estimate& est();  // the estimate and its sigmas (copied out when first asked for after a change)
  bool converged(double now);
  Health health(double now) const;

  // the filter (kf.x, kf.P) and its model matrices, public for the equality tests
  VecN x = VecN::Zero();
  MatN P = MatN::Zero();
  MatN F = MatN::Identity(), Q = MatN::Zero();
  MatN6 B = MatN6::Zero();
  Eigen::Matrix<double, 3, 3> R_force;
  Eigen::Matrix<double, 2, 2> R_incl;
  Eigen::Matrix<double, 1, 1> R_usnd;
  Eigen::Matrix<double, 1, NX> H_usnd = Eigen::Matrix<double, 1, NX>::Zero();
  Eigen::Matrix<double, 2, NX> H_incl = Eigen::Matrix<double, 2, NX>::Zero();
  double incl_alpha = 0.0;
  SensorTrack arm, incl, usnd;
  // the inputs of the last discretisation (for the equality tests)
  const Mat6& last_M() const { return key_M_; }
  const Mat6& last_K() const { return key_K_; }
  const Mat64& last_W() const { return key_W_; }
  const Vec6& last_u() const { return u_; }
  // the ultrasonic's predictions of the last lag + 1 cycles, oldest first (the per-cycle equality tests)
  std::vector<double> usnd_history() const;
  void set_usnd_history(const std::vector<double>& h);
  void touch() { published_ = false; }  // x or P were set from outside

 private:
  template <int NZ>
  bool update_(SensorTrack& track, const Eigen::Matrix<double, NZ, 1>& y, const Eigen::Matrix<double, NZ, NX>& H,
               const Eigen::Matrix<double, NZ, NZ>& R, const Eigen::Matrix<double, NZ, 1>& z, double now,
               const int* observed, int n_observed, const double* widen = nullptr);
  void discretise_(const Mat6& M, const Mat6& K, const Mat64& W);

  EstimatorConfig cfg_;
  double dt_;
  MatN P0_ = MatN::Zero();
  Vec4 P0_mass_ = Vec4::Zero();
  double corr_cycles_ = 0.0;
  Eigen::Matrix<double, 6, NX> R_ = Eigen::Matrix<double, 6, NX>::Zero();  // acceleration rows of A
  Mat6 Minv_ = Mat6::Zero();                                               // acceleration rows of Bc
  Eigen::Matrix<double, 6, NX> rhs_ = Eigen::Matrix<double, 6, NX>::Zero();
  Eigen::Matrix<double, 6, NX> pos_eye_ = Eigen::Matrix<double, 6, NX>::Zero();
  Eigen::Matrix<double, 2, NX> T_tilt_y_ = Eigen::Matrix<double, 2, NX>::Zero();
  Eigen::Matrix<double, 2, 6> acc_sel_a_ = Eigen::Matrix<double, 2, 6>::Zero();
  Vec6 u_ = Vec6::Zero();
  // _disc_key: the inputs of the last discretisation, compared bit for bit
  Mat6 key_M_, key_K_;
  Mat64 key_W_;
  bool disc_have_ = false;
  std::vector<double> usnd_hist_;  // a ring of capacity lag + 1 (deque(maxlen=lag + 1))
  size_t hist_n_ = 0, hist_head_ = 0;
  Estimate est_;
  bool published_ = false;
  bool ok_since_set_ = false;
  double ok_since_ = 0.0;
};

}  // namespace ctrl
