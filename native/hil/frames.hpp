// One CAN frame on the boundary between Python and the compiled engines (mirrors hil/frames.py): a fixed
// 24-byte record, so a step's frames cross in one bytes object instead of one python-can Message each.
#pragma once
#include <cstdint>
#include <cstring>

namespace hil {

enum FrameFlags : uint8_t { FRAME_EXTENDED = 1, FRAME_REMOTE = 2, FRAME_ERROR = 4, FRAME_FD = 8 };

struct RawFrame {
  uint32_t id = 0;
  uint8_t dlc = 0;  // bytes of data (classic CAN: 0..8)
  uint8_t flags = 0;
  uint16_t pad = 0;
  uint8_t data[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  double t = 0.0;  // receive timestamp (s); on send, ignored
};
static_assert(sizeof(RawFrame) == 24, "hil/frames.py packs '<IBBH8sd'");

}  // namespace hil
