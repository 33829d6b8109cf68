// The controller's pure cycle, compiled (mirrors controller/core.py: the same halves, the same order of
// operations). Decoded frames and the time in; the valve command, status and a cycle record out. No sockets, no
// clock, no allocation in a steady cycle, no exceptions but the reference's own (a configuration the suspension
// cannot carry, a PD bandwidth the valves cannot reach, an inverse kinematics that does not converge: ValueError
// in both engines).
//
//   command  ingest frames -> joint state -> Kalman predict -> safety state machine -> law -> limits -> valve
//   finish   this cycle's measurement updates (one cycle late for the law) -> the observer's torque model ->
//            the cycle record -> CTRL_STATUS when due
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "controller/config.hpp"
#include "controller/consistency.hpp"
#include "controller/estimator.hpp"
#include "controller/joint_observer.hpp"
#include "controller/laws.hpp"
#include "controller/model_cache.hpp"
#include "controller/record.hpp"
#include "controller/safety.hpp"
#include "controller/sensing.hpp"
#include "controller/trajectory.hpp"
#include "controller/vehicle_model.hpp"
#include "hil/codec.hpp"

namespace ctrl {

constexpr double STATUS_PERIOD = 0.010;
enum RxFlags : int { RX_ENCODER = 1, RX_SYNC = 2 };  // what an accepted frame is, for the runner's clock

// The cycle's continuous state: what the per-cycle equality tests copy from the reference before each cycle, so
// that rounding differences (numpy's BLAS against Eigen) cannot compound through the controller's own feedback
// (tests/native/test_controller_native.py; everything discrete evolves on its own and is compared exactly).
struct ContinuousState {
  VecN x = VecN::Zero();
  MatN P = MatN::Zero();
  std::vector<double> usnd_hist;  // oldest first
  Vec3 obs_q = Vec3::Zero(), obs_qd = Vec3::Zero(), obs_qdd = Vec3::Zero(), obs_a_d = Vec3::Zero(),
       obs_tau = Vec3::Zero();
  Vec3 limiter_prev = Vec3::Zero(), q_des = Vec3::Zero();
  Vec6 qs_prev = Vec6::Zero(), qs_rate = Vec6::Zero();
};

class ControllerCore {
 public:
  // model: pin.Model.saveToString() of the controller's model; G_body: VehicleModel.G_body of that model
  ControllerCore(const ControllerConfig& cfg, const std::string& model, const Vec6& G_body);

  // -- the cycle -------------------------------------------------------------------------------------------
  // queue one decoded frame or rejection for the coming cycle; returns its RxFlags when accepted
  int take(const hil::Decoded& d);
  double sync_step() const { return sync_step_; }  // STEP of the last accepted BENCH_SYNC
  // the first half over the queued items: the valve command (ACTIVE and percent) the runner sends at once
  void command(double now, bool& active, Vec3& cmd);
  bool finish();  // the second half; true when a CTRL_STATUS is due (its signals: `status`)
  void status(hil::Values& v) const;  // CTRL_STATUS signals (DBC order; COUNTER, CRC ignored by the codec)
  const CycleRecord& record() const { return rec_; }

  // -- operator requests from outside the bus (controller.goals; goals.cpp), between cycles -----------------
  std::string goal_blocker(double now) const;         // why a new goal cannot start now ("": it can)
  std::string target_blocker(const Vec3& target_V);  // why a target (vehicle frame) is outside the workspace
  // goals.check_move: the target's workspace check, then the line from the setpoint now to the target held to
  // the joints' rate and torque limits (controller.feasibility, through `feasibility`: a static check of about
  // 2 ms, once per move request, kept in the Python that `hil config check` runs too)
  std::string move_blocker(const Vec3& target_V, double duration, Profile profile, double now);
  // (start - shoulder, target - shoulder, duration, profile, q, law) -> "" or why the move is infeasible
  std::function<std::string(const Vec3&, const Vec3&, double, int, const Vec3&, int)> feasibility;
  void start_line(const Vec3& target_V, double now, double duration, Profile profile, int move_id);
  void remote_disable() { remote_disable_ = true; }  // ENABLE reads low for the coming cycle only
  void remote_enable_edge() { req_.enable_edge = true; }
  bool bus_fault = false;  // set by the runner from the bus edge (hil.busguard) before each cycle

  // -- state, for runners and tests ------------------------------------------------------------------------
  State state() const { return safety_.state; }
  uint32_t latched() const { return safety_.latched; }
  const Requests& requests() const { return req_; }
  long rejected_total() const { return rejected_total_; }
  long overruns = 0;
  const Vec3& shoulder_V() const { return shoulder_V_; }
  const Vec3& q() const { return q_; }
  bool has_latest(int msg) const { return have_[static_cast<size_t>(msg)]; }
  const std::array<double, dbc::MAX_SIGNALS>& latest(int msg) const { return latest_[static_cast<size_t>(msg)]; }
  VehicleEstimator* estimator() { return est_.get(); }
  JointObserver& observer() { return obs_; }
  CachedModel& model() { return mm_; }
  const ControllerConfig& config() const { return cfg_; }
  void set_continuous(const ContinuousState& s);

 private:
  // the inputs (inputs.cpp, controller/inputs.py; `take` too)
  uint32_t ingest_(double now);
  void update_measurements_();
  void joint_state_(const double* v, double now);
  bool arm_force_due_(double now);
  // the safety conditions (conditions.cpp, controller/conditions.py)
  bool outside_limits_(const Vec3& q) const;
  const Required& required_(Sensing s) const { return required_cache_[static_cast<size_t>(s)]; }
  uint32_t input_faults_(Sensing s, double now);
  uint32_t plant_faults_() const;
  std::string blockers_(double now, bool stale_checked) const;
  // what an enabled controller does (enabled.cpp, controller/enabled.py)
  void view_(double now, VehicleView& view, Vec3& x_e, Vec3& xd_e);
  void on_enable_(double now);
  void start_move_(double now);
  void control_(double now, Vec3& torque, Vec3& x_des, Vec3& x_e, double& err);
  void diverged_(double now);                // enabled.diverged
  const Vec3* learnt_(Vec3& out, bool fresh = false);  // enabled.learnt: nullptr when not compensating

  ControllerConfig cfg_;
  CachedModel mm_;
  Vec6 G_body_;
  double dt_;
  InputClock clock_;
  SafetyMachine safety_;
  Requests req_;
  CommandLimiter limiter_;
  Latest latest_{};
  std::array<bool, dbc::N_MESSAGES> have_{};
  std::unique_ptr<VehicleModel> vm_;
  ShapeModels shape_models_;  // parsed at construction: not inside the cycle of the first encoder frame
  std::unique_ptr<VehicleEstimator> est_;
  JointObserver obs_;
  Vec3 q_ = Vec3::Zero(), qd_ = Vec3::Zero();
  bool have_enc_ = false;
  double t_enc_ = 0.0;
  Law law_ = Law::JT;
  Sensing sensing_ = Sensing::IDEAL;
  bool have_line_ = false;
  Line line_;  // JT: inertial frame; PD: vehicle frame (fixed base)
  Vec3 q_des_ = Vec3::Zero();
  PDGains gains_;
  int move_id_ = 0;
  bool have_qs_prev_ = false;
  Vec6 qs_prev_ = Vec6::Zero(), qs_rate_ = Vec6::Zero();
  // the rejected-frame window: (time, count) in a ring
  std::vector<std::pair<double, long>> rej_;
  size_t rej_head_ = 0, rej_n_ = 0;
  long rej_in_window_ = 0;
  long rejected_total_ = 0;
  double t_status_ = -std::numeric_limits<double>::infinity();
  double t_arm_force_ = -std::numeric_limits<double>::infinity();
  Vec3 shoulder_V_;
  std::array<Required, 5> required_cache_;
  Vec3 q_low_, q_high_;
  bool beyond_limits_ = false;
  CycleRecord rec_;
  ConsistencyMonitor monitor_;
  uint32_t notices_ = 0;  // announced, not faults (ESTIMATOR_DIVERGED): in FAULTS until the next enable
  bool degraded_ = false;  // this enable's sensing degraded from LIMITED: the estimate is not used
  // the mass parameters the law uses (enabled.learnt): bounded (mass_model.mass_bounds), held while
  // the limiter clamps
  Vec4 theta_lo_ = Vec4::Zero(), theta_hi_ = Vec4::Zero(), theta_law_ = Vec4::Zero();
  bool remote_disable_ = false;
  std::vector<hil::Decoded> queue_;
  double sync_step_ = 0.0;
  // what `finish` still has to do (controller.inputs.Late)
  struct Late {
    bool pending = false;
    double now = 0.0;
    bool arm_force = false, incl = false, usnd = false;
    double pitch = 0.0, roll = 0.0, range = 0.0;
    State state = State::INIT;
    bool active = false;
    Vec3 torque = Vec3::Zero(), cmd = Vec3::Zero();
  } late_;
};

}  // namespace ctrl
