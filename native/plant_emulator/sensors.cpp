// Sensor models (mirrors plant_emulator/sensors.py; see sensors.hpp).
#include "plant_emulator/sensors.hpp"

#include <algorithm>

namespace plant {
namespace {
constexpr double INCL_LIMIT = 0.7854;  // rad, the DBC range of PITCH and ROLL
constexpr double PI = 3.141592653589793;
// numpy's clip, NaN passing through
inline double clip(double x, double lo, double hi) { return std::min(std::max(x, lo), hi); }
// R @ x and R.T @ x (numpy's matmul may sum in another order: last-bit differences in the sensors only)
inline Vec3 mul(const Mat3& R, const Vec3& x) {
  return Vec3(R(0, 0) * x[0] + R(0, 1) * x[1] + R(0, 2) * x[2], R(1, 0) * x[0] + R(1, 1) * x[1] + R(1, 2) * x[2],
              R(2, 0) * x[0] + R(2, 1) * x[1] + R(2, 2) * x[2]);
}
inline Vec3 mul_t(const Mat3& R, const Vec3& x) {
  return Vec3(R(0, 0) * x[0] + R(1, 0) * x[1] + R(2, 0) * x[2], R(0, 1) * x[0] + R(1, 1) * x[1] + R(2, 1) * x[2],
              R(0, 2) * x[0] + R(1, 2) * x[1] + R(2, 2) * x[2]);
}
}  // namespace

bool Encoders::sample(double t, double* q) {
  V out;
  if (!read(t, out)) return false;
  const double hi = PI - 5e-5;
  for (int i = 0; i < 3; ++i) {
    const double x = out[i];
    const double y = (-PI > x) ? -PI : x;  // Python's min(max(x, -pi), hi)
    q[i] = (hi < y) ? hi : y;
  }
  return true;
}

Inclinometer::Inclinometer(const SensorParams& p, double dt, double g, const FaultSchedule& f, Draws& rng)
    : Sensor<2>(p, dt, INCLINOMETER, f, rng), p_(p.position[0], p.position[1], p.position[2]),
      f_filt_(0.0, 0.0, g), v_prev_(Vec3::Zero()), g_(g), dt_(dt),
      alpha_(1.0 - std::exp(-2.0 * PI * p.cutoff_hz * dt)) {}

void Inclinometer::reset(const Mat3& R) {
  f_filt_ = mul_t(R, Vec3(0.0, 0.0, g_));
  has_prev_ = false;
}

void Inclinometer::update(const Mat3& R, const Vec3& v_l, const Vec3& w_l) {
  const double wx = w_l[0], wy = w_l[1], wz = w_l[2], px = p_[0], py = p_[1], pz = p_[2];
  const Vec3 v_world = mul(R, v_l + Vec3(wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px));
  const Vec3 a_world = has_prev_ ? Vec3((v_world - v_prev_) / dt_) : Vec3::Zero();
  v_prev_ = v_world;
  has_prev_ = true;
  const Vec3 f_sensor = mul_t(R, a_world + Vec3(0.0, 0.0, g_));
  f_filt_ += alpha_ * (f_sensor - f_filt_);
  const double fx = f_filt_[0], fy = f_filt_[1], fz = f_filt_[2];
  push(V(std::atan2(-fx, std::hypot(fy, fz)), std::atan2(fy, fz)));
}

bool Inclinometer::sample(double t, double* pitch_roll) {
  V out;
  if (!read(t, out)) return false;
  pitch_roll[0] = clip(out[0], -INCL_LIMIT, INCL_LIMIT);
  pitch_roll[1] = clip(out[1], -INCL_LIMIT, INCL_LIMIT);
  return true;
}

Ultrasonic::Ultrasonic(const SensorParams& p, double dt, const FaultSchedule& f, Draws& rng)
    : Sensor<1>(p, dt, ULTRASONIC, f, rng), p_(p.position[0], p.position[1], p.position[2]),
      ground_z_(p.position[2] - p.ground_clearance) {}

void Ultrasonic::update(const Vec3& r, const Mat3& R) {
  V x;
  x[0] = (r + mul(R, p_))[2] - ground_z_;
  push(x);
}

bool Ultrasonic::sample(double t, double* range) {
  V out;
  if (!read(t, out)) return false;
  range[0] = clip(out[0], 0.05, 5.0);
  return true;
}

}  // namespace plant
