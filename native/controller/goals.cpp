// The operator's requests from outside the bus, compiled (mirrors the rules of controller/goals.py that the
// cycle runs: goal state, target, move and the line to it). ControllerCore's members, declared in core.hpp.
#include "controller/core.hpp"

#include <cmath>

#include "controller/py_format.hpp"

namespace ctrl {

std::string ControllerCore::goal_blocker(double now) const {  // goals.check_goal_state
  if (safety_.state != State::ENABLED) return std::string("state ") + state_name(safety_.state) + ": goals need ENABLED";
  if (have_line_ && !line_.done(now))
    return "move " + std::to_string(move_id_) + " is still running (ends at t=" + fmt("%.3f", line_.t_end()) + " s)";
  return "";
}

std::string ControllerCore::target_blocker(const Vec3& target_V) {  // goals.check_target
  const Vec3 dv = target_V - shoulder_V_;
  const double dist = std::sqrt(dv.dot(dv));
  if (!target_V.allFinite()) return "target is not finite";
  const double reach = mm_.reach();
  if (dist > reach)
    return "target " + fmt("%.3f", dist) + " m from the shoulder, beyond the arm's reach of " + fmt("%.3f", reach) +
           " m";
  Vec3 q_goal;
  if (!mm_.ik(target_V, q_, q_goal)) return "target has no inverse-kinematics solution from the current pose";
  const double margin = cfg_.limits.joint_margin;
  bool outside = false;
  for (int i = 0; i < 3; ++i)
    outside = outside || q_goal[i] < mm_.lower()[i] + margin || q_goal[i] > mm_.upper()[i] - margin;
  if (outside) {
    std::string list = "[";
    for (int i = 0; i < 3; ++i) {
      if (i) list += ", ";
      list += py_float(std::nearbyint(q_goal[i] * 1000.0) / 1000.0);  // np.round(q, 3)
    }
    return "target needs joints " + list + "] rad, outside the joint limits";
  }
  return "";
}

std::string ControllerCore::move_blocker(const Vec3& target_V, double duration, Profile profile, double now) {
  std::string why = target_blocker(target_V);
  if (!why.empty() || !have_line_ || !feasibility) return why;
  Vec3 start, v, a;
  line_.at(now, start, v, a);  // JT: inertial frame, within the vehicle's deflection of its own frame
  return feasibility(start - shoulder_V_, target_V - shoulder_V_, duration, static_cast<int>(profile), q_,
                     static_cast<int>(law_));
}

void ControllerCore::start_line(const Vec3& target_V, double now, double duration, Profile profile, int move_id) {
  Vec3 start, v, a;
  line_.at(now, start, v, a);
  line_ = Line(start, target_V, now, duration, profile);
  have_line_ = true;
  move_id_ = move_id;
}

}  // namespace ctrl
