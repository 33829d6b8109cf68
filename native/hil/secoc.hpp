// SecOC-style authentication (mirrors hil/secoc.py): the trip+count freshness value of a sender and a
// receiver's reconstruction of it from the 4-bit COUNTER, with its freshness rules (no lock-out: a frame without
// the key never moves the receiver's view); the authenticator is HMAC-SHA256 (OpenSSL's libcrypto) over cantools' SecOC authentication data.
// Every constant and rule is the Python module's; tests/native/test_codec_native.py holds them equal.
#pragma once

#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <string>

namespace hil {

constexpr int SECOC_COUNTER_MODULO = 16;
constexpr int LOSS_WINDOW = 2;
constexpr int TRIP_WINDOW = 2;
constexpr int ACQUIRE_TRIPS = 64;
constexpr double ROLL_S = 1.0;
constexpr int ROLL_FRAMES = 1008;
constexpr int CONFIRM = 4;
constexpr int SEARCH_AFTER = 16;
constexpr int ATTACK_LIMIT = 3;
constexpr int ATTACK_WINDOW = 64;

int roll_frames(double cycle_time_s);
uint64_t truncate_mac(const uint8_t digest[32], int bits);

// HMAC-SHA256 of one key over cantools' SecOC authentication data (data id u16 BE, the first `length` payload
// bytes, the 64-bit freshness BE). The keyed context is set up once and re-initialised per frame (OpenSSL
// keeps the key's inner and outer pads): 0.5 us a MAC instead of 1.2 us for the one-shot HMAC().
class Authenticator {
 public:
  explicit Authenticator(const std::string& key);
  ~Authenticator();
  Authenticator(const Authenticator&) = delete;
  Authenticator& operator=(const Authenticator&) = delete;
  void operator()(uint16_t data_id, const uint8_t* payload, int length, uint64_t fv, uint8_t digest[32]);

 private:
  struct Impl;
  std::unique_ptr<Impl> p_;
};

using TripGet = std::function<int64_t(const std::string&)>;
using TripSet = std::function<void(const std::string&, int64_t)>;

class FreshnessTx {
 public:
  FreshnessTx(std::string name, const TripGet& get, TripSet set, int roll);
  uint64_t next();
  int64_t trip;
  int64_t count = -1;

 private:
  std::string name_;
  TripSet set_;
  int roll_;
};

class FreshnessRx {
 public:
  FreshnessRx(std::string name, const TripGet& get, TripSet set, int roll = ROLL_FRAMES);
  bool synced() const { return count >= 0; }
  // Freshness values the sender may have used for a frame carrying `counter`, most likely first.
  int candidates(int counter, uint64_t* out) const;  // returns how many (at most 1 + 2 + 2 + 62)
  // Counts the last accepted frame jumped over that carry `counter` (at most 2): a genuine frame there means
  // the jump was a forged frame's chance match. Returns how many.
  int late(int counter, uint64_t out[LOSS_WINDOW]) const;
  int back(uint64_t fv);  // a frame found by `late`: back in the genuine stream at its count (lost 0)
  // The latest value already passed that carries `counter`; false when there is none.
  bool reused(int counter, uint64_t& fv) const;
  // An authenticated frame: true and `lost` when accepted, false while pending (an unexpected trip).
  bool verified(uint64_t fv, int& lost);
  void failed();

  int64_t trip;
  int64_t count = -1;
  int64_t checks = 0;
  std::deque<int64_t> fail_at;
  int64_t failures = 0;
  int64_t fails_since_ok = 0;
  bool attack = false;
  int64_t attacks = 0;
  bool has_pending = false;
  uint64_t pending = 0;
  int pending_run = 0;
  bool has_behind = false;
  int64_t behind_trip = 0, behind_lo = 0, behind_hi = 0;  // counts the last accepted frame skipped

 private:
  void in_step(int counter, uint64_t out[LOSS_WINDOW]) const;
  void check(bool failed);
  int commit(int64_t t, int64_t c, int lost);
  std::string name_;
  TripSet set_;
  int roll_;
};

}  // namespace hil
