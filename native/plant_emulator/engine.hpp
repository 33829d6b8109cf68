// The compiled plant engine: the plant's codec around its core, so that one step is frames in, step, frames out
// (the engine API of plant_emulator/engine.py, whose Python engine is hil.codec.Codec + plant_emulator.core).
//
//   sample(lockstep)  the frames due now, encoded by the plant's codec (COUNTER, CRC, MAC) and, under a `corrupt`
//                     fault, one bit flipped on the wire with the fault's probability;
//   receive(frames)   each received frame checked and decoded by the plant's codec, handed to the valve unit (or
//                     its rejection); returns the bits (1 << message index) of the messages accepted;
//   cycle(frames)     receive, advance, sample: a whole lockstep step in one call.
#pragma once

#include "hil/codec.hpp"
#include "hil/frames.hpp"
#include "plant_emulator/core.hpp"

namespace plant {

class PlantEngine {
 public:
  PlantEngine(const PlantParams& p, hil::CodecConfig codec, hil::TripStore store)
      : core(p), codec(std::move(codec), std::move(store)) {}

  int sample(bool lockstep, hil::RawFrame* out);  // fills out[0..MAX_OUT), returns how many
  uint32_t receive(const hil::RawFrame* in, int n);
  int cycle(const hil::RawFrame* in, int n, bool lockstep, hil::RawFrame* out) {
    receive(in, n);
    core.advance();
    return sample(lockstep, out);
  }

  PlantCore core;
  hil::Codec codec;

 private:
  Outgoing due_[MAX_OUT];
  hil::Decoded decoded_;
};

}  // namespace plant
