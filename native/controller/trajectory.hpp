// Rest-to-rest straight-line moves with sinusoidal velocity profiles, the paper's Fig. 2 task (mirrors
// hil/trajectory.py, the same IEEE operations in the same order: points bit for bit those of the reference).
#pragma once

#include <cmath>

#include "controller/config.hpp"

namespace ctrl {

// (s, s_dot, s_ddot) at time tau into a move of duration T; clamped before and after.
inline void profile(Profile kind, double tau, double T, double& s, double& sd, double& sdd) {
  if (tau <= 0.0) {
    s = sd = sdd = 0.0;
    return;
  }
  if (tau >= T) {
    s = 1.0;
    sd = sdd = 0.0;
    return;
  }
  if (kind == Profile::ONE_MINUS_COS) {
    const double w = 2.0 * M_PI / T;
    s = tau / T - std::sin(w * tau) / (2.0 * M_PI);
    sd = (1.0 - std::cos(w * tau)) / T;
    sdd = w * std::sin(w * tau) / T;
    return;
  }
  const double w = M_PI / T;
  s = 0.5 * (1.0 - std::cos(w * tau));
  sd = 0.5 * w * std::sin(w * tau);
  sdd = 0.5 * w * w * std::cos(w * tau);
}

// A straight line from p0 to p1 in `duration` seconds, starting at time t0.
struct Line {
  Vec3 p0 = Vec3::Zero(), p1 = Vec3::Zero(), d = Vec3::Zero();
  double t0 = 0.0, duration = 1e-9;
  Profile kind = Profile::ONE_MINUS_COS;

  Line() = default;
  Line(const Vec3& a, const Vec3& b, double t, double T, Profile k) : p0(a), p1(b), d(b - a), t0(t), duration(T), kind(k) {}

  // (x, x_dot, x_ddot) at time t
  void at(double t, Vec3& x, Vec3& xd, Vec3& xdd) const {
    double s, sd, sdd;
    profile(kind, t - t0, duration, s, sd, sdd);
    for (int i = 0; i < 3; ++i) {
      x[i] = p0[i] + d[i] * s;
      xd[i] = d[i] * sd;
      xdd[i] = d[i] * sdd;
    }
  }
  bool done(double t) const { return t - t0 >= duration; }
  double t_end() const { return t0 + duration; }
};

// Stay at p (a zero-length line).
inline Line hold(const Vec3& p, double t) { return Line(p, p, t, 1e-9, Profile::ONE_MINUS_COS); }

}  // namespace ctrl
