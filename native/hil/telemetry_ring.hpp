// The producer side of hil/telemetry/ring.py, the same layout word for word: the compiled controller engine
// writes each cycle's record straight into the telemetry sidecar's shared-memory ring, so that the loop's
// whole share of telemetry is one call (no bytes object, no Python copy, no Python index arithmetic).
// The indices are stored with release / loaded with acquire semantics: the consumer sees a slot's bytes
// once it sees the write index, on any CPU (the Python producer relies on x86-64's store order instead).
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <string>

namespace hil {

class RingProducer {
 public:
  static constexpr size_t SLOT = 512, HEADER = 128, RAW = 288;  // ring.SLOT, ring.HEADER, schema.RAW_SIZE
  static constexpr size_t W = 0, DROPPED = 1, R = 8, REQUESTS = 9;  // header words (ring.py)
  static constexpr size_t REFUSED_MAX = SLOT - RAW - 2;
  enum : int { WRITTEN = 1, MAIL = 2 };  // offer()'s flags: the record went in; the sidecar posted mail

  void attach(uint8_t* base, uint64_t slots) {
    base_ = base;
    slots_ = slots;
    w_ = load(W, __ATOMIC_RELAXED);
    r_ = load(R, __ATOMIC_ACQUIRE);
    dropped_ = load(DROPPED, __ATOMIC_RELAXED);
    seen_ = load(REQUESTS, __ATOMIC_RELAXED);
  }
  void detach() { base_ = nullptr; }
  bool attached() const { return base_ != nullptr; }
  uint64_t offered() const { return w_ + dropped_; }

  // the slot for the next record, or nullptr (and the sample counted as dropped) when the ring is full
  uint8_t* next() {
    if (w_ - r_ >= slots_) {
      r_ = load(R, __ATOMIC_ACQUIRE);  // the consumer's copies are done: the slots are free
      if (w_ - r_ >= slots_) {
        __atomic_store_n(word(DROPPED), ++dropped_, __ATOMIC_RELAXED);
        return nullptr;
      }
    }
    return base_ + HEADER + (w_ % slots_) * SLOT;
  }
  // after the record is in `slot`: its refusal text (cut as ring.py cuts it), then the write index
  void commit(uint8_t* slot, const std::string& refused) {
    const uint16_t n = static_cast<uint16_t>(std::min(refused.size(), REFUSED_MAX));
    std::memcpy(slot + RAW, &n, sizeof n);
    std::memcpy(slot + RAW + 2, refused.data(), n);
    __atomic_store_n(word(W), ++w_, __ATOMIC_RELEASE);
  }
  // whether the sidecar posted mail (the REQUESTS word moved) since the last look
  bool mail() {
    const uint64_t q = load(REQUESTS, __ATOMIC_ACQUIRE);
    if (q == seen_) return false;
    seen_ = q;
    return true;
  }

 private:
  uint64_t* word(size_t i) const { return reinterpret_cast<uint64_t*>(base_) + i; }
  uint64_t load(size_t i, int order) const { return __atomic_load_n(word(i), order); }

  uint8_t* base_ = nullptr;
  uint64_t slots_ = 0, w_ = 0, r_ = 0, dropped_ = 0, seen_ = 0;
};

}  // namespace hil
