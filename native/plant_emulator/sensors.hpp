// Sensor models (mirrors plant_emulator/sensors.py): what each sensor node puts on the bus, sampled from the
// true state. Each model is fed the true quantity every plant step (`push`: its latency line, and the
// inclinometer's internal filter, run at the plant rate); when its frame is due, `read` takes the delayed value
// with bias, noise and the injected faults. Quantisation to the frame's resolution is the codec's.
//
// Noise: the Python reference draws rng.normal(0, sigma, n) from one numpy Generator per sensor; here the same
// Generator's standard normals arrive in blocks (`Draws`, topped up by the bindings before a step), and each value
// is 0.0 + sigma * z, numpy's own formula: the same numbers.
#pragma once

#include <cmath>
#include <limits>
#include <vector>

#include "hil/model/model.hpp"
#include "plant_emulator/faults.hpp"

namespace plant {

using hil::Mat3;
using hil::Vec3;

// Pre-drawn random numbers of one numpy Generator, consumed in order (no Python in the cycle).
struct Draws {
  std::vector<double> buf;
  size_t pos = 0;
  bool exhausted = false;  // a step asked for more than was topped up (a bug: the bindings raise)
  double next() {
    if (pos >= buf.size()) {
      exhausted = true;
      return std::numeric_limits<double>::quiet_NaN();
    }
    return buf[pos++];
  }
  size_t left() const { return buf.size() - pos; }
  void top_up(const double* x, size_t n) {
    buf.erase(buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(pos));
    pos = 0;
    buf.insert(buf.end(), x, x + n);
  }
};

// Schedule, latency line and faults (bias step, noise burst, stuck, dropout) common to all sensors.
template <int N>
class Sensor {
 public:
  using V = Eigen::Matrix<double, N, 1>;

  Sensor(const SensorParams& p, double dt, int target, const FaultSchedule& faults, Draws& rng)
      : period_(period_steps(p.rate_hz, dt)), noise_(p.noise), target_(target), faults_(faults), rng_(rng),
        line_(static_cast<size_t>(p.latency_steps) + 1) {
    for (int i = 0; i < N; ++i) bias_[i] = p.bias[static_cast<size_t>(i)];
  }
  static long period_steps(double rate_hz, double dt) {
    const double r = std::nearbyint(1.0 / (rate_hz * dt));  // Python's round(): half to even
    return r < 1.0 ? 1 : static_cast<long>(r);
  }
  bool due(long step) const { return step % period_ == 0; }
  void push(const V& x) {  // a deque of maxlen latency + 1
    if (size_ < line_.size()) {
      line_[(head_ + size_) % line_.size()] = x;
      ++size_;
    } else {
      line_[head_] = x;
      head_ = (head_ + 1) % line_.size();
    }
  }
  // The delayed reading with bias, noise and faults; false when the frame is dropped.
  bool read(double t, V& out) {
    out = line_[head_] + bias_;
    if (const FaultParams* f = faults_.active(target_, BIAS_STEP, t)) out = (out.array() + f->magnitude).matrix();
    const FaultParams* burst = faults_.active(target_, NOISE_BURST, t);
    const double sigma = noise_ * (burst != nullptr ? burst->magnitude : 1.0);
    if (sigma > 0.0)
      for (int i = 0; i < N; ++i) out[i] = out[i] + (0.0 + sigma * rng_.next());
    if (faults_.active(target_, STUCK, t) != nullptr) {
      if (!has_stuck_) {
        stuck_ = has_last_ ? last_ : out;
        has_stuck_ = true;
      }
      out = stuck_;
    } else {
      has_stuck_ = false;
    }
    last_ = out;
    has_last_ = true;
    return !faults_.dropped(target_, t);
  }

 private:
  long period_;
  double noise_;
  V bias_;
  int target_;
  const FaultSchedule& faults_;
  Draws& rng_;
  std::vector<V> line_;
  size_t head_ = 0, size_ = 0;
  V stuck_ = V::Zero(), last_ = V::Zero();
  bool has_stuck_ = false, has_last_ = false;
};

class Encoders : public Sensor<3> {
 public:
  Encoders(const SensorParams& p, double dt, const FaultSchedule& f, Draws& rng) : Sensor<3>(p, dt, ENCODERS, f, rng) {}
  // Q1..Q3, clipped to the DBC's [-pi, pi - 5e-5]; false when dropped
  bool sample(double t, double* q);
};

// Tilt of the low-pass filtered specific force at the mounting point, in the chassis frame: vehicle
// accelerations leak into the reading, as in a real inclinometer.
class Inclinometer : public Sensor<2> {
 public:
  Inclinometer(const SensorParams& p, double dt, double g, const FaultSchedule& f, Draws& rng);
  void reset(const Mat3& R);  // start settled at rest in orientation R
  void update(const Mat3& R, const Vec3& v_l, const Vec3& w_l);  // one plant step of the internal filter
  bool sample(double t, double* pitch_roll);  // clipped to +-INCL_LIMIT

 private:
  Vec3 p_, f_filt_, v_prev_;
  bool has_prev_ = false;
  double g_, dt_, alpha_;
};

// Vertical distance from the mounting point to a flat ground.
class Ultrasonic : public Sensor<1> {
 public:
  Ultrasonic(const SensorParams& p, double dt, const FaultSchedule& f, Draws& rng);
  void update(const Vec3& r, const Mat3& R);
  bool sample(double t, double* range);  // clipped to [0.05, 5]

 private:
  Vec3 p_;
  double ground_z_;
};

}  // namespace plant
