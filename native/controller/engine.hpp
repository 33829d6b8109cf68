// The compiled engine of controller/engine.py: the controller's codec (hil::Codec) and its cycle
// (ControllerCore) in one object, so that one call takes a step's raw frames and returns the frames to send.
// A "compiled cycle" is this: frames in (decode, checks) -> the core -> frames out (encode, MAC).
#pragma once

#include <string>
#include <utility>
#include <vector>

#include "controller/core.hpp"
#include "hil/codec.hpp"
#include "hil/frames.hpp"
#include "hil/telemetry_ring.hpp"

namespace ctrl {

class Engine {
 public:
  Engine(const ControllerConfig& cfg, const std::string& model, const Vec6& G_body, hil::CodecConfig codec,
         hil::TripStore store)
      : codec_(std::move(codec), std::move(store)), core_(cfg, model, G_body) {}

  // decode and queue received frames; returns the RxFlags of the accepted ones
  int receive(const hil::RawFrame* frames, size_t n) {
    int flags = 0;
    for (size_t i = 0; i < n; ++i) {
      codec_.decode(frames[i], dec_);
      flags |= core_.take(dec_);
    }
    return flags;
  }
  // the cycle up to its command: the VALVE_CMD frame to send at once
  void command(double now, hil::RawFrame& out) {
    bool active;
    Vec3 cmd;
    core_.command(now, active, cmd);
    valve(active, cmd, out);
  }
  // the rest of the cycle; true (and the CTRL_STATUS frame) when a status is due
  bool finish(hil::RawFrame& out) {
    const bool due = core_.finish();
    if (logging_) log_cycle();
    if (!due) return false;
    hello(out);
    return true;
  }
  // the runner's record of every cycle (controller.record.CycleLog: binary records and the refusal text at
  // each change), kept here while on so that a lockstep bench does not cross into Python for it every cycle
  void start_log(size_t cycles = 0) {  // room for `cycles` records up front: a run of known length never regrows
    logging_ = true;
    log_.clear();
    log_.resize(cycles * RAW_RECORD_SIZE);  // written once, so that the pages are mapped before the run: the
    log_.clear();                           // lockstep bench took a page fault every 14 cycles (perf)
    refusals_.clear();
    last_refused_.clear();
  }
  void take_log(std::vector<uint8_t>& records, std::vector<std::pair<double, std::string>>& refusals) {
    records.swap(log_);
    refusals.swap(refusals_);
    log_.clear();
    refusals_.clear();
  }
  void hello(hil::RawFrame& out) {  // a CTRL_STATUS frame now
    core_.status(values_);
    codec_.encode(dbc::CTRL_STATUS::INDEX, values_, out);
  }
  void valve(bool active, const Vec3& cmd, hil::RawFrame& out) {  // a VALVE_CMD frame
    namespace v = dbc::VALVE_CMD;
    values_.fill(0.0);
    values_[v::ACTIVE] = active ? 1.0 : 0.0;
    values_[v::VALVE_J1] = cmd[0];
    values_[v::VALVE_J2] = cmd[1];
    values_[v::VALVE_J3] = cmd[2];
    codec_.encode(v::INDEX, values_, out);
  }

  ControllerCore& core() { return core_; }
  hil::Codec& codec() { return codec_; }

  // telemetry (controller.compiled.CompiledEngine.offer_ring): the last cycle's record into the sidecar's
  // ring, numbered by the ring's count of offered samples; returns RingProducer's WRITTEN | MAIL flags
  int offer_ring() {
    if (!ring.attached()) return 0;
    int flags = 0;
    if (uint8_t* slot = ring.next()) {
      const CycleRecord& r = core_.record();
      pack_raw(r, static_cast<uint32_t>(ring.offered()), slot);
      ring.commit(slot, r.refused);
      flags |= hil::RingProducer::WRITTEN;
    }
    if (ring.mail()) flags |= hil::RingProducer::MAIL;
    return flags;
  }
  hil::RingProducer ring;
  static_assert(hil::RingProducer::RAW == RAW_RECORD_SIZE, "the ring's slot holds one binary record");

 private:
  hil::Codec codec_;
  ControllerCore core_;
  hil::Decoded dec_;
  hil::Values values_{};
  bool logging_ = false;
  std::vector<uint8_t> log_;
  std::vector<std::pair<double, std::string>> refusals_;
  std::string last_refused_;

  void log_cycle() {
    const CycleRecord& r = core_.record();
    const size_t at = log_.size();
    log_.resize(at + RAW_RECORD_SIZE);
    pack_raw(r, static_cast<uint32_t>(at / RAW_RECORD_SIZE), log_.data() + at);
    if (r.refused != last_refused_) {
      last_refused_ = r.refused;
      refusals_.emplace_back(r.t, r.refused);
    }
  }
};

}  // namespace ctrl
