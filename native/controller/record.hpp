// The cycle record, compiled (mirrors controller/record.py's CycleRecord) and its binary telemetry form
// (hil.telemetry.schema.pack_raw, schema v1): what the publisher sends and the daemon's --record log stores.
#pragma once

#include <cstdint>
#include <string>

#include "controller/config.hpp"

namespace ctrl {

// Everything one cycle decided, for telemetry, the daemon's record and log replay (controller.record.CycleRecord).
struct CycleRecord {
  double t = 0.0;
  int state = 0, law = 0, sensing = 0, move_id = 0;
  bool move_active = false;
  uint32_t faults = 0;
  int estimator = 0;
  bool active = false;
  Vec3 q = Vec3::Zero(), qd = Vec3::Zero(), x_des = Vec3::Zero(), x_e = Vec3::Zero(), torque = Vec3::Zero(),
       cmd = Vec3::Zero();
  Vec6 est_delta = Vec6::Zero(), est_sigma = Vec6::Zero();
  double nis_incl = 0.0, nis_usnd = 0.0;
  long rejected = 0;
  std::string refused;
};
constexpr int RAW_RECORD_SIZE = 288;  // hil.telemetry.schema.RAW_SIZE
// the binary form of a record (hil.telemetry.schema.pack_raw, schema v1) into out[RAW_RECORD_SIZE]
void pack_raw(const CycleRecord& r, uint32_t seq, uint8_t* out);

}  // namespace ctrl
