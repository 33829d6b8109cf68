// The in-process lockstep between the two compiled engines (hil/bench/inprocess.py; the driver is
// native/hil/bench/inprocess.cpp): each engine hands the driver a port, plain C functions over the engine
// object, in a PyCapsule named PORT_CAPSULE. Why a port and not the engine's C++ type: every extension module
// links its own copy of nanobind and of hil_native, so neither engine's type can be cast in another module, and
// controller/ and plant_emulator/ never include each other; a port is all the driver needs of either.
//
// Every function returns the frames it wrote (or 0), or -1 with a Python exception set (the engines' own
// call-backs into Python: the plant's random streams, the controller's move check); the driver then stops.
#pragma once

#include "hil/frames.hpp"

namespace hil {

constexpr const char* PORT_CAPSULE = "mobman.lockstep_port.v1";
constexpr int PORT_MAX_FRAMES = 32;  // the most frames either engine sends in one step (plant: MAX_OUT)

struct LockstepPort {
  void* self = nullptr;  // the engine; it outlives the driver's call (the harness holds both engines)
  // the plant: the frames due now (sample(lockstep=True)); receive + advance + sample (cycle); receive + advance
  int (*sample)(void* self, RawFrame* out) = nullptr;
  int (*cycle)(void* self, const RawFrame* in, int n, RawFrame* out) = nullptr;
  int (*finish)(void* self, const RawFrame* in, int n) = nullptr;
  // the controller: receive + command + finish at `now` (its step): the frames to send
  int (*step)(void* self, const RawFrame* in, int n, double now, RawFrame* out) = nullptr;
};

}  // namespace hil
