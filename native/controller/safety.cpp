// Names of the safety layer's states and faults, as the Python reference prints them (controller/safety.py).
#include "controller/safety.hpp"

namespace ctrl {
namespace {
const char* const FAULT_NAMES[] = {"ENC_TIMEOUT",   "INCL_TIMEOUT",   "USND_TIMEOUT",    "OPER_TIMEOUT",
                                   "PLANT_TIMEOUT", "BENCH_TIMEOUT",  "BAD_FRAMES",      "AUTH_FAIL",
                                   "CMD_SATURATED", "TRACKING_ERROR", "JOINT_LIMIT",     "ESTIMATOR_FAULT",
                                   "PLANT_FAULT",   "PLANT_INACTIVE", "LOCKSTEP",        "BUS_FAULT",
                                   "ESTIMATOR_DIVERGED"};
constexpr int N_FAULTS = sizeof(FAULT_NAMES) / sizeof(FAULT_NAMES[0]);
}  // namespace

const char* state_name(State s) {
  switch (s) {
    case State::INIT: return "INIT";
    case State::READY: return "READY";
    case State::ENABLED: return "ENABLED";
    case State::FAULT: return "FAULT";
    default: return "ESTOP";
  }
}

std::string fault_repr(uint32_t bits) {
  if (bits == 0) return "<Fault: 0>";
  std::string names;
  uint32_t unknown = bits;
  for (int i = 0; i < N_FAULTS; ++i)
    if (bits & (1u << i)) {
      if (!names.empty()) names += '|';
      names += FAULT_NAMES[i];
      unknown &= ~(1u << i);
    }
  if (unknown) {  // bits without a member: Python shows them as a number after the names
    if (!names.empty()) names += '|';
    names += std::to_string(unknown);
  }
  return "<Fault." + names + ": " + std::to_string(bits) + ">";
}

uint32_t timeout_fault(int msg) {
  namespace d = dbc;
  switch (msg) {
    case d::JOINT_ENCODERS::INDEX: return fault::ENC_TIMEOUT;
    case d::INCLINOMETER::INDEX: return fault::INCL_TIMEOUT;
    case d::ULTRASONIC::INDEX: return fault::USND_TIMEOUT;
    case d::OPERATOR_CMD::INDEX: return fault::OPER_TIMEOUT;
    case d::PLANT_STATUS::INDEX: return fault::PLANT_TIMEOUT;
    case d::BENCH_EE_POS::INDEX:
    case d::BENCH_EE_VEL::INDEX:
    case d::BENCH_VEH_POS::INDEX:
    case d::BENCH_VEH_ATT::INDEX:
    case d::BENCH_VEH_VEL::INDEX:
    case d::BENCH_VEH_RATE::INDEX: return fault::BENCH_TIMEOUT;
    default: return fault::ENC_TIMEOUT;
  }
}

}  // namespace ctrl
