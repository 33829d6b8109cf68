// Consistency monitor of the vehicle estimator (mirrors controller/consistency.py): the inclinometer's NIS summed
// over a sliding window of frames against chi2.ppf(p, 2 x window) (computed by the Python side); beyond it for
// `consistency_persist` s, or a tilt variance beyond max_tilt_sigma^2, the filter has diverged.
#pragma once

#include <cmath>
#include <vector>

#include "controller/config.hpp"

namespace ctrl {

class ConsistencyMonitor {
 public:
  explicit ConsistencyMonitor(const EstimatorConfig& cfg)
      : window_(static_cast<size_t>(cfg.consistency_window)),
        bound_(cfg.consistency_bound),
        persist_(cfg.consistency_persist),
        max_var_(cfg.max_tilt_sigma * cfg.max_tilt_sigma),
        ring_(window_, 0.0) {}

  void reset() {
    n_ = head_ = 0;
    nis_sum = 0.0;
    beyond_ = false;
  }

  // one inclinometer frame's NIS (gated or taken)
  void frame(double nis, double now) {
    ring_[(head_ + n_) % window_] = nis;  // append to the deque(maxlen=window)
    if (n_ < window_)
      ++n_;
    else
      head_ = (head_ + 1) % window_;
    if (n_ < window_) return;
    double s = 0.0;
    for (size_t i = 0; i < n_; ++i) s += ring_[(head_ + i) % window_];  // oldest first, as the deque iterates
    nis_sum = s;
    if (s > bound_) {
      if (!beyond_) {
        beyond_ = true;
        beyond_since_ = now;
      }
    } else {
      beyond_ = false;
    }
  }

  bool diverged(double now, double var_roll, double var_pitch) const {
    if (var_roll > max_var_ || var_pitch > max_var_ || std::isnan(var_roll) || std::isnan(var_pitch)) return true;
    return beyond_ && now - beyond_since_ >= persist_ - 1e-9;
  }

  double nis_sum = 0.0;

 private:
  size_t window_;
  double bound_, persist_, max_var_;
  std::vector<double> ring_;
  size_t n_ = 0, head_ = 0;
  bool beyond_ = false;
  double beyond_since_ = 0.0;
};

}  // namespace ctrl
