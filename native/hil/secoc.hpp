// SecOC-style authentication (mirrors hil/secoc.py): the trip+count freshness value of a sender and a
// receiver's reconstruction of it from the 4-bit COUNTER, with the count-and-latch defence against forged
// MACs; the authenticator is HMAC-SHA256 (OpenSSL's libcrypto) over cantools' SecOC authentication data.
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
constexpr int FAIL_LIMIT = 3;
constexpr int FAIL_WINDOW = 64;
constexpr int UNLOCK_AFTER = 4;
constexpr int UNSYNC_AFTER = 16;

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
  FreshnessRx(std::string name, const TripGet& get, TripSet set);
  bool synced() const { return count >= 0; }
  // Freshness values the sender may have used for a frame carrying `counter`, most likely first.
  int candidates(int counter, uint64_t* out) const;  // returns how many (at most 1 + 2 + 2 + 62)
  bool verified(uint64_t fv);
  void failed();

  int64_t trip;
  int64_t count = -1;
  bool locked = false;
  int run = 0;
  int64_t checks = 0;
  std::deque<int64_t> fail_at;
  int fails_in_row = 0;
  int64_t locks = 0;
  bool has_lead = false;
  uint64_t lead = 0;
  int lead_run = 0;

 private:
  std::string name_;
  TripSet set_;
};

}  // namespace hil
