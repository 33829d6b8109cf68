// AUTOSAR E2E profile 2 (mirrors hil/e2e.py): CRC-8H2F over the payload after the CRC byte, then the data id
// the 4-bit counter selects. The CRC is Boost.CRC's (poly 0x2F, init 0xFF, xor-out 0xFF, no reflection).
#pragma once
#include <cstdint>

namespace hil {
uint8_t e2e_crc(const uint8_t* payload, int length, const uint8_t data_ids[16]);
}
