// The safety conditions the controller cycle collects, compiled (mirrors controller/conditions.py, and the
// enable blockers ControllerCore.command lists): ControllerCore's members, declared in core.hpp.
#include "controller/core.hpp"

namespace ctrl {
namespace d = dbc;

bool ControllerCore::outside_limits_(const Vec3& q) const {
  for (int i = 0; i < 3; ++i)
    if (q[i] < q_low_[i] || q[i] > q_high_[i]) return true;
  return false;
}

uint32_t ControllerCore::input_faults_(Sensing s, double now) {
  const Required& r = required_(s);
  uint32_t f = clock_.stale_faults(r.msg.data(), r.n, now);
  if (s == Sensing::LIMITED && est_ && est_->health(now) == Health::FAULT) f |= fault::ESTIMATOR_FAULT;
  if (beyond_limits_) f |= fault::JOINT_LIMIT;
  return f;
}

uint32_t ControllerCore::plant_faults_() const {
  if (!have_[d::PLANT_STATUS::INDEX]) return 0;
  const auto& ps = latest_[d::PLANT_STATUS::INDEX];
  uint32_t f = 0;
  if (ps[d::PLANT_STATUS::WATCHDOG_TRIPPED] != 0.0 || ps[d::PLANT_STATUS::ESTOP_LATCHED] != 0.0)
    f |= fault::PLANT_FAULT;  // AUTH_FAULT is a report (plant_emulator.valve_unit)
  if (ps[d::PLANT_STATUS::LOCKSTEP_TIMEOUT] != 0.0) f |= fault::LOCKSTEP;
  return f;
}

// the enable blockers joined as the reference joins them (only built when an enable edge asks)
std::string ControllerCore::blockers_(double now, bool not_converged) const {
  std::string out;
  auto add = [&out](const std::string& s) {
    if (!out.empty()) out += "; ";
    out += s;
  };
  if (req_.enable_edge) {
    const Required& r = required_(sensing_);
    for (int i = 0; i < r.n; ++i)
      if (!clock_.fresh(r.msg[static_cast<size_t>(i)], now))
        add(std::string(d::MESSAGES[r.msg[static_cast<size_t>(i)]].name) + " stale");
  }
  if (bus_fault) add("bus fault");
  if (!have_enc_) add("no encoder frame yet");
  if (sensing_ == Sensing::LIMITED && est_) {
    const Health h = est_->health(now);
    if (h != Health::OK)
      add(std::string("estimator ") + health_name(h));
    else if (not_converged)
      add("estimator not converged yet");
  }
  return out;
}

}  // namespace ctrl
