// The compiled plant engine (see engine.hpp).
#include "plant_emulator/engine.hpp"

namespace plant {

int PlantEngine::sample(bool lockstep, hil::RawFrame* out) {
  const int n = core.sample(lockstep, due_);
  const double t = core.t();
  Draws& wire = core.draws[RNG_WIRE];
  for (int i = 0; i < n; ++i) {
    const Outgoing& o = due_[i];
    hil::RawFrame& f = out[i];
    codec.encode(o.msg, o.values, f);
    f.t = t;
    // the wire's bit flip (plant_emulator.engine.PythonEngine draws the same two uniforms)
    if (o.corrupt_probability > 0.0 && wire.next() < o.corrupt_probability) {
      const int bit = static_cast<int>(wire.next() * static_cast<double>(8 * f.dlc));
      f.data[bit / 8] ^= static_cast<uint8_t>(1u << (bit % 8));
    }
  }
  return n;
}

uint32_t PlantEngine::receive(const hil::RawFrame* in, int n) {
  uint32_t accepted = 0;
  for (int i = 0; i < n; ++i) {
    codec.decode(in[i], decoded_);
    if (decoded_.reason == hil::Reason::NONE) {
      core.receive_frame(decoded_.msg, decoded_.values);
      accepted |= 1u << decoded_.msg;
    } else {
      core.receive_rejection(decoded_.msg, decoded_.reason);
    }
  }
  return accepted;
}

}  // namespace plant
