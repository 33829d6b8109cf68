// The cycle record's binary form (mirrors hil.telemetry.schema.pack_raw; see record.hpp).
#include "controller/record.hpp"

#include <algorithm>
#include <cstring>

namespace ctrl {
namespace {
void put_u16(uint8_t*& p, uint16_t v) { std::memcpy(p, &v, 2), p += 2; }
void put_u32(uint8_t*& p, uint32_t v) { std::memcpy(p, &v, 4), p += 4; }
void put_f64(uint8_t*& p, double v) { std::memcpy(p, &v, 8), p += 8; }
template <typename V>
void put_vec(uint8_t*& p, const V& v) {
  for (int i = 0; i < v.size(); ++i) put_f64(p, v[i]);
}
}  // namespace

void pack_raw(const CycleRecord& r, uint32_t seq, uint8_t* out) {  // little-endian hosts only (x86, arm64)
  uint8_t* p = out;
  put_u16(p, 1);  // SCHEMA_VERSION
  put_u16(p, RAW_RECORD_SIZE);
  put_u32(p, seq);
  put_f64(p, r.t);
  const int small[] = {r.state, r.law, r.sensing, r.move_id, r.move_active, r.active, r.estimator};
  for (int v : small) *p++ = static_cast<uint8_t>(v);
  *p++ = 0;
  put_u32(p, r.faults);
  put_u32(p, static_cast<uint32_t>(std::min<long>(r.rejected, 0xFFFFFFFFL)));
  put_f64(p, r.nis_incl);
  put_f64(p, r.nis_usnd);
  put_vec(p, r.q), put_vec(p, r.qd), put_vec(p, r.x_des), put_vec(p, r.x_e), put_vec(p, r.torque);
  put_vec(p, r.cmd), put_vec(p, r.est_delta), put_vec(p, r.est_sigma);
}

}  // namespace ctrl
