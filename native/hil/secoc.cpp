#include "hil/secoc.hpp"

#include <openssl/evp.h>
#include <openssl/core_names.h>
#include <openssl/params.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace hil {

int roll_frames(double cycle_time_s) {
  if (cycle_time_s <= 0) return ROLL_FRAMES;
  const double periods = std::nearbyint(ROLL_S / cycle_time_s / SECOC_COUNTER_MODULO);  // Python round()
  return SECOC_COUNTER_MODULO * std::max(1, static_cast<int>(periods));
}

uint64_t truncate_mac(const uint8_t digest[32], int bits) {
  const int nbytes = (bits + 7) / 8;
  uint64_t v = 0;
  for (int i = 0; i < nbytes; ++i) v = (v << 8) | digest[i];
  return v >> ((8 - bits % 8) % 8);
}

struct Authenticator::Impl {
  EVP_MAC* mac = nullptr;
  EVP_MAC_CTX* ctx = nullptr;
};

Authenticator::Authenticator(const std::string& key) : p_(std::make_unique<Impl>()) {
  p_->mac = EVP_MAC_fetch(nullptr, "HMAC", nullptr);
  p_->ctx = p_->mac != nullptr ? EVP_MAC_CTX_new(p_->mac) : nullptr;
  char digest_name[] = "SHA256";
  OSSL_PARAM params[] = {OSSL_PARAM_construct_utf8_string("digest", digest_name, 0), OSSL_PARAM_construct_end()};
  if (p_->ctx == nullptr ||
      EVP_MAC_init(p_->ctx, reinterpret_cast<const unsigned char*>(key.data()), key.size(), params) != 1)
    throw std::runtime_error("OpenSSL: HMAC-SHA256 unavailable");
}

Authenticator::~Authenticator() {
  EVP_MAC_CTX_free(p_->ctx);
  EVP_MAC_free(p_->mac);
}

void Authenticator::operator()(uint16_t data_id, const uint8_t* payload, int length, uint64_t fv,
                               uint8_t digest[32]) {
  uint8_t auth[2 + 64 + 8];
  auth[0] = static_cast<uint8_t>(data_id >> 8);
  auth[1] = static_cast<uint8_t>(data_id & 0xFF);
  for (int i = 0; i < length; ++i) auth[2 + i] = payload[i];
  for (int i = 0; i < 8; ++i) auth[2 + length + i] = static_cast<uint8_t>(fv >> (56 - 8 * i));
  size_t n = 0;
  if (EVP_MAC_init(p_->ctx, nullptr, 0, nullptr) != 1 ||  // same key: the pads are kept
      EVP_MAC_update(p_->ctx, auth, static_cast<size_t>(2 + length + 8)) != 1 ||
      EVP_MAC_final(p_->ctx, digest, &n, 32) != 1 || n != 32)
    throw std::runtime_error("OpenSSL: HMAC-SHA256 failed");
}

FreshnessTx::FreshnessTx(std::string name, const TripGet& get, TripSet set, int roll)
    : trip(get(name) + 1), name_(std::move(name)), set_(std::move(set)), roll_(roll) {
  if (roll < SECOC_COUNTER_MODULO || roll % SECOC_COUNTER_MODULO)
    throw std::invalid_argument(name_ + ": roll period is not a multiple of 16 frames");
  set_(name_, trip);
}

uint64_t FreshnessTx::next() {
  count += 1;
  if (count >= roll_) {
    trip += 1;
    set_(name_, trip);
    count = 0;
  }
  return (static_cast<uint64_t>(trip) << 32) | static_cast<uint64_t>(count);
}

FreshnessRx::FreshnessRx(std::string name, const TripGet& get, TripSet set)
    : trip(get(name)), name_(std::move(name)), set_(std::move(set)) {}

namespace {
inline int64_t pymod(int64_t a, int64_t m) { return ((a % m) + m) % m; }
constexpr uint64_t LOW32 = 0xFFFFFFFFull;
}  // namespace

int FreshnessRx::candidates(int counter, uint64_t* out) const {
  int n = 0;
  if (has_lead) {
    const int64_t base = static_cast<int64_t>(lead & LOW32) + 1;
    out[n++] = (lead & ~LOW32) | static_cast<uint64_t>(base + pymod(counter - base, SECOC_COUNTER_MODULO));
  }
  if (synced()) {
    const int64_t base = count + 1 + pymod(counter - (count + 1), SECOC_COUNTER_MODULO);
    for (int k = 0; k < LOSS_WINDOW; ++k)
      out[n++] = (static_cast<uint64_t>(trip) << 32) | static_cast<uint64_t>(base + k * SECOC_COUNTER_MODULO);
  }
  for (int t = 1; t <= TRIP_WINDOW; ++t)
    out[n++] = (static_cast<uint64_t>(trip + t) << 32) | static_cast<uint64_t>(counter);
  if (!synced() && counter == 0 && !has_lead)
    for (int t = TRIP_WINDOW + 1; t <= ACQUIRE_TRIPS; ++t) out[n++] = static_cast<uint64_t>(trip + t) << 32;
  return n;
}

bool FreshnessRx::verified(uint64_t fv) {
  checks += 1;
  fails_in_row = 0;
  const int64_t t = static_cast<int64_t>(fv >> 32), c = static_cast<int64_t>(fv & LOW32);
  if (t > trip + TRIP_WINDOW) {  // a far trip found by the wide search: a lead until confirmed
    if (!has_lead || t != static_cast<int64_t>(lead >> 32)) {
      has_lead = true, lead = fv, lead_run = 0;
      return false;
    }
    lead = fv, lead_run += 1;
    if (lead_run < UNLOCK_AFTER - 1) return false;
    locked = true, run = UNLOCK_AFTER - 1;
  }
  has_lead = false;
  if (t != trip) {
    trip = t;
    set_(name_, trip);
  }
  count = c;
  if (!locked) return true;
  run += 1;
  if (run >= UNLOCK_AFTER) {
    locked = false;
    fail_at.assign(FAIL_LIMIT - 1, checks);  // probation: one more failure relocks
  }
  return false;
}

void FreshnessRx::failed() {
  checks += 1;
  run = 0;
  has_lead = false;
  fails_in_row += 1;
  fail_at.push_back(checks);
  while (!fail_at.empty() && fail_at.front() <= checks - FAIL_WINDOW) fail_at.pop_front();
  if (!locked && static_cast<int>(fail_at.size()) >= FAIL_LIMIT) {
    locked = true;
    locks += 1;
  }
  if (fails_in_row >= UNSYNC_AFTER) count = -1;
}

}  // namespace hil
