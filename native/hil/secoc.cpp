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

FreshnessRx::FreshnessRx(std::string name, const TripGet& get, TripSet set, int roll)
    : trip(get(name)), name_(std::move(name)), set_(std::move(set)), roll_(roll) {}

namespace {
inline int64_t pymod(int64_t a, int64_t m) { return ((a % m) + m) % m; }
constexpr uint64_t LOW32 = 0xFFFFFFFFull;
inline uint64_t fv_of(int64_t t, int64_t c) { return (static_cast<uint64_t>(t) << 32) | static_cast<uint64_t>(c); }
}  // namespace

void FreshnessRx::in_step(int counter, uint64_t out[LOSS_WINDOW]) const {
  const int64_t base = count + 1 + pymod(counter - (count + 1), SECOC_COUNTER_MODULO);
  for (int k = 0; k < LOSS_WINDOW; ++k) {
    const int64_t p = base + k * SECOC_COUNTER_MODULO;
    out[k] = p < roll_ ? fv_of(trip, p) : fv_of(trip + 1, p - roll_);
  }
}

int FreshnessRx::candidates(int counter, uint64_t* out) const {
  int n = 0;
  if (has_pending) {
    const int64_t base = static_cast<int64_t>(pending & LOW32) + 1;
    out[n++] = (pending & ~LOW32) | static_cast<uint64_t>(base + pymod(counter - base, SECOC_COUNTER_MODULO));
  }
  uint64_t steps[LOSS_WINDOW];
  const bool s = synced();
  if (s) {
    in_step(counter, steps);
    for (int k = 0; k < LOSS_WINDOW; ++k) out[n++] = steps[k];
  }
  for (int t = 1; t <= TRIP_WINDOW; ++t) {
    const uint64_t fv = fv_of(trip + t, counter);
    if (s && std::find(steps, steps + LOSS_WINDOW, fv) != steps + LOSS_WINDOW) continue;
    out[n++] = fv;
  }
  const bool searching = !s || fails_since_ok >= SEARCH_AFTER;
  if (searching && counter == 0 && !has_pending)
    for (int t = TRIP_WINDOW + 1; t <= ACQUIRE_TRIPS; ++t) out[n++] = fv_of(trip + t, 0);
  return n;
}

int FreshnessRx::late(int counter, uint64_t out[LOSS_WINDOW]) const {
  if (!has_behind) return 0;
  int n = 0;
  for (int64_t p = behind_lo + pymod(counter - behind_lo, SECOC_COUNTER_MODULO); p <= behind_hi && n < LOSS_WINDOW;
       p += SECOC_COUNTER_MODULO)
    out[n++] = fv_of(behind_trip, p);
  return n;
}

int FreshnessRx::back(uint64_t fv) {
  check(false);
  return commit(static_cast<int64_t>(fv >> 32), static_cast<int64_t>(fv & LOW32), 0);
}

bool FreshnessRx::reused(int counter, uint64_t& fv) const {
  if (!synced()) return false;
  const int64_t p = count - pymod(count - counter, SECOC_COUNTER_MODULO);
  if (p < 0) return false;
  fv = fv_of(trip, p);
  return true;
}

void FreshnessRx::check(bool failed) {
  checks += 1;
  if (failed) fail_at.push_back(checks);
  while (!fail_at.empty() && fail_at.front() <= checks - ATTACK_WINDOW) fail_at.pop_front();
  const bool a = static_cast<int>(fail_at.size()) >= ATTACK_LIMIT;
  if (a && !attack) attacks += 1;
  attack = a;
}

int FreshnessRx::commit(int64_t t, int64_t c, int lost) {
  has_pending = false, pending_run = 0, has_behind = false;
  if (t != trip) {
    trip = t;
    set_(name_, trip);
  }
  count = c;
  fails_since_ok = 0;
  return lost;
}

bool FreshnessRx::verified(uint64_t fv, int& lost) {
  check(false);
  const int64_t t = static_cast<int64_t>(fv >> 32), c = static_cast<int64_t>(fv & LOW32);
  if (synced()) {
    uint64_t steps[LOSS_WINDOW];
    in_step(static_cast<int>(pymod(c, SECOC_COUNTER_MODULO)), steps);
    if (std::find(steps, steps + LOSS_WINDOW, fv) != steps + LOSS_WINDOW) {
      const int64_t pos = t == trip ? c : roll_ + c;
      const bool skipped = t == trip && c > count + 1;
      const int64_t lo = count + 1;
      lost = commit(t, c, static_cast<int>(pos - count - 1));
      if (skipped) has_behind = true, behind_trip = t, behind_lo = lo, behind_hi = c - 1;
      return true;
    }
  }
  if (has_pending && t == static_cast<int64_t>(pending >> 32) && c > static_cast<int64_t>(pending & LOW32))
    pending = fv, pending_run += 1;
  else
    has_pending = true, pending = fv, pending_run = 1;
  if (!synced() && t <= trip + TRIP_WINDOW) {  // the receiver's start: nothing in step to protect
    lost = commit(t, c, static_cast<int>(c));
    return true;
  }
  if (pending_run < CONFIRM) return false;
  lost = commit(t, c, static_cast<int>(c + 1 - CONFIRM));
  return true;
}

void FreshnessRx::failed() {
  failures += 1;
  fails_since_ok += 1;
  check(true);
}

}  // namespace hil
