#include "hil/e2e.hpp"

#include <boost/crc.hpp>

namespace hil {
uint8_t e2e_crc(const uint8_t* payload, int length, const uint8_t data_ids[16]) {
  boost::crc_optimal<8, 0x2F, 0xFF, 0xFF, false, false> crc;
  crc.process_bytes(payload + 1, static_cast<size_t>(length - 1));
  const uint8_t id = data_ids[payload[1] & 0x0F];
  crc.process_byte(id);
  return crc.checksum();
}
}  // namespace hil
