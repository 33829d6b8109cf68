// The compiled codec (see codec.hpp). Same checks in the same order as hil/codec.py's Codec.decode: frame
// type, known id, consumed, DLC, CRC, (MAC and freshness | counter), ranges; a rejected frame changes no
// receive state except the SecOC failure counts. Encoding refuses what the DBC does not let the node send.
#include "hil/codec.hpp"

#include <cmath>
#include <cstdio>

#include "hil/e2e.hpp"
#include "hil/secoc.hpp"

namespace hil {

namespace {
constexpr int COUNTER_MODULO = 16;
constexpr int RESYNC_RUN = 3;
constexpr const char* REASON_NAMES[] = {
    "",           "bad_frame_type",   "unknown_id",   "not_consumed", "wrong_dlc",
    "bad_crc",    "bad_mac",          "unsynced",     "auth_pending", "freshness_reused", "no_key",
    "counter_repeated", "counter_jump", "out_of_range", "decode_error"};
static_assert(sizeof(REASON_NAMES) / sizeof(REASON_NAMES[0]) == static_cast<size_t>(Reason::N_REASONS));

inline int pymod(int a, int m) { return ((a % m) + m) % m; }
bool is_protocol(const char* name) {
  return std::string_view(name) == "CRC" || std::string_view(name) == "COUNTER" || std::string_view(name) == "MAC";
}
std::string fmt_g(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}
std::string hex_id(uint32_t id) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%03X", id);
  return buf;
}
}  // namespace

const char* reason_name(Reason r) { return REASON_NAMES[static_cast<int>(r)]; }

Codec::Codec(CodecConfig cfg, TripStore store) : cfg_(std::move(cfg)), store_(std::move(store)) {
  rx_counter_.fill(-1);
  rx_pending_.fill({-1, 0});
  for (int k = 0; k < dbc::N_MESSAGES; ++k) {
    const auto& m = dbc::MESSAGES[k];
    for (int j = 0; j < m.n_signals; ++j) {
      const auto& s = m.signals[j];
      const double a = std::nearbyint((s.minimum - s.offset) / s.scale);
      const double b = std::nearbyint((s.maximum - s.offset) / s.scale);
      ranges_[k][j] = {!is_protocol(s.name), std::min(a, b), std::max(a, b)};
    }
    auto it = cfg_.keys.find(m.name);
    if (it == cfg_.keys.end() || !m.secured) continue;
    auth_[k] = std::make_unique<Authenticator>(it->second);
    if (m.senders & cfg_.sender_nodes)
      fv_tx_[k] = std::make_unique<FreshnessTx>(m.name, store_.get, store_.set, roll_frames(m.cycle_time_s));
    if (consumes(k))
      fv_rx_[k] = std::make_unique<FreshnessRx>(m.name, store_.get, store_.set, roll_frames(m.cycle_time_s));
  }
}

Codec::~Codec() = default;

uint64_t Codec::mac(int msg, const uint8_t* data, uint64_t fv) {
  const auto& m = dbc::MESSAGES[msg];
  uint8_t digest[32];
  (*auth_[msg])(m.secoc_data_id, data, m.secoc_length, fv, digest);
  return truncate_mac(digest, m.auth_bits);
}

void Codec::encode(int msg, const Values& values, RawFrame& out) {
  if (msg < 0 || msg >= dbc::N_MESSAGES) throw EncodeError("no such message");
  const auto& m = dbc::MESSAGES[msg];
  if (!may_send(msg)) {  // the TX allowlist: the same line as hil.codec
    std::string senders;
    for (int i = 0; i < dbc::N_NODES; ++i)
      if (m.senders & (1u << i)) senders += (senders.empty() ? "" : ", ") + std::string(dbc::NODE_NAMES[i]);
    throw NotASender(cfg_.node_label + " may not send " + m.name + " (DBC sender: " +
                     (senders.empty() ? "none" : senders) + ")");
  }
  Values v = values;
  uint64_t fv = 0;
  int counter;
  FreshnessTx* tx = fv_tx_[msg].get();
  if (tx != nullptr) {
    fv = tx->next();
    counter = static_cast<int>(fv & (COUNTER_MODULO - 1));
  } else {
    counter = tx_counter_[msg];
    tx_counter_[msg] = static_cast<uint8_t>((counter + 1) % COUNTER_MODULO);
  }
  v[m.i_counter] = counter;
  v[m.i_crc] = 0;
  if (m.i_mac >= 0) v[m.i_mac] = 0;
  out = RawFrame{};
  out.id = m.frame_id;
  out.dlc = m.length;
  if (!m.pack(v.data(), out.data)) {
    for (int j = 0; j < m.n_signals; ++j) {
      const auto& s = m.signals[j];
      const double tol = std::fabs(s.scale) * 1e-6;
      if (!(v[j] >= s.minimum - tol && v[j] <= s.maximum + tol))
        throw EncodeError(std::string(m.name) + ": signal " + s.name + " = " + fmt_g(v[j]) + " outside [" +
                          fmt_g(s.minimum) + ", " + fmt_g(s.maximum) + "]");
    }
    throw EncodeError(std::string(m.name) + ": a value outside its range");
  }
  out.data[0] = e2e_crc(out.data, m.e2e_length, m.e2e_data_ids);
  if (tx != nullptr) {
    v[m.i_crc] = out.data[0];
    v[m.i_mac] = static_cast<double>(mac(msg, out.data, fv));
    m.pack(v.data(), out.data);
  }
}

Reason Codec::reject(Reason r, int msg, uint32_t id, Decoded& out) {
  if (msg >= 0)
    stats_[msg][static_cast<int>(r)] += 1;
  else
    stats_unknown_[{id, r}] += 1;
  out.reason = r;
  return r;
}

bool Codec::out_of_range(int msg, const Values& v, std::string* detail) const {
  const auto& m = dbc::MESSAGES[msg];
  for (int j = 0; j < m.n_signals; ++j) {
    const RawRange& r = ranges_[msg][j];
    if (!r.check) continue;
    const auto& s = m.signals[j];
    // hil.codec._Range: integer signals compared in raw counts (round half to even, as Python's round)
    const double raw = std::nearbyint((v[j] - s.offset) / s.scale);
    if (raw < r.lo || raw > r.hi) {
      if (detail != nullptr)
        *detail = std::string(s.name) + "=" + fmt_g(v[j]) + " outside [" + fmt_g(s.minimum) + ", " +
                  fmt_g(s.maximum) + "]";
      return true;
    }
  }
  return false;
}

void Codec::decode(const RawFrame& in, Decoded& out, std::string* detail) {
  out.reason = Reason::NONE;
  out.id = in.id;
  out.t = in.t;
  out.lost = 0;
  out.msg = -1;
  if (in.flags & (FRAME_EXTENDED | FRAME_REMOTE | FRAME_ERROR | FRAME_FD)) {
    if (detail) *detail = "not a classic data frame";
    reject(Reason::BAD_FRAME_TYPE, -1, in.id, out);
    return;
  }
  const int k = dbc::index_of_id(in.id);
  if (k < 0) {
    if (detail) *detail = "id " + hex_id(in.id) + " is not in the DBC";
    reject(Reason::UNKNOWN_ID, -1, in.id, out);
    return;
  }
  out.msg = k;
  const auto& m = dbc::MESSAGES[k];
  if (!consumes(k)) {
    if (detail) *detail = cfg_.node_label + " does not read " + m.name;
    reject(Reason::NOT_CONSUMED, k, in.id, out);
    return;
  }
  if (in.dlc != m.length) {
    if (detail) *detail = std::to_string(in.dlc) + " bytes, expected " + std::to_string(m.length);
    reject(Reason::WRONG_DLC, k, in.id, out);
    return;
  }
  if (!(m.length >= 2 && in.data[0] == e2e_crc(in.data, m.e2e_length, m.e2e_data_ids))) {
    if (detail) *detail = "E2E profile 2 CRC mismatch";
    reject(Reason::BAD_CRC, k, in.id, out);
    return;
  }
  m.unpack(in.data, out.values.data());
  const int counter = static_cast<int>(out.values[m.i_counter]);
  if (m.i_mac >= 0) {
    FreshnessRx* rx = fv_rx_[k].get();
    if (rx != nullptr) {
      const uint64_t tag = static_cast<uint64_t>(out.values[m.i_mac]);
      uint64_t cand[1 + LOSS_WINDOW + ACQUIRE_TRIPS];
      const int n = rx->candidates(counter, cand);
      int ok = -1;
      for (int i = 0; i < n && ok < 0; ++i)
        if (mac(k, in.data, cand[i]) == tag) ok = i;
      int lost = 0;
      if (ok < 0) {
        uint64_t late[LOSS_WINDOW];
        const int n_late = rx->late(counter, late);
        for (int i = 0; i < n_late && ok < 0; ++i)
          if (mac(k, in.data, late[i]) == tag) ok = i;
        if (ok >= 0) lost = rx->back(late[ok]);  // the genuine sender behind a forged frame's chance match
      } else if (!rx->verified(cand[ok], lost)) {
        if (detail) *detail = "new trip not yet confirmed";
        reject(Reason::AUTH_PENDING, k, in.id, out);
        return;
      }
      if (ok < 0) {
        const bool synced = rx->synced();
        uint64_t old = 0;
        const bool has_old = rx->reused(counter, old);
        rx->failed();
        if (has_old && mac(k, in.data, old) == tag) {
          if (detail) *detail = "freshness value already used";
          reject(Reason::FRESHNESS_REUSED, k, in.id, out);
        } else if (!synced) {
          if (detail) *detail = "no later trip authenticates";
          reject(Reason::UNSYNCED, k, in.id, out);
        } else {
          if (detail) *detail = "authenticator mismatch";
          reject(Reason::BAD_MAC, k, in.id, out);
        }
        return;
      }
      if (out_of_range(k, out.values, detail)) {
        reject(Reason::OUT_OF_RANGE, k, in.id, out);
        return;
      }
      rx_counter_[k] = counter;
      out.lost = lost;
      if (lost) lost_[k] += static_cast<uint64_t>(lost);
      accepted_[k] += 1;
      return;
    }
    if (cfg_.require_auth) {
      if (detail) *detail = std::string("no key for ") + m.name;
      reject(Reason::NO_KEY, k, in.id, out);
      return;
    }
  }
  const int last = rx_counter_[k];
  int lost = 0;
  if (last >= 0) {
    const int delta = pymod(counter - last, COUNTER_MODULO);
    if (delta == 0 || delta > cfg_.max_counter_delta) {
      // out of sequence: the stream's counter stays; RESYNC_RUN frames in sequence with each other re-anchor it
      const auto [pend, prev_run] = rx_pending_[k];
      const int run = (pend >= 0 && pymod(counter - pend, COUNTER_MODULO) == 1) ? prev_run + 1 : 1;
      if (run < RESYNC_RUN) {
        rx_pending_[k] = {counter, run};
        if (delta == 0) {
          if (detail) *detail = "counter " + std::to_string(counter) + " repeated";
          reject(Reason::COUNTER_REPEATED, k, in.id, out);
        } else {
          if (detail) *detail = "counter " + std::to_string(last) + " -> " + std::to_string(counter);
          reject(Reason::COUNTER_JUMP, k, in.id, out);
        }
        return;
      }
    } else {
      lost = delta - 1;
    }
  }
  if (out_of_range(k, out.values, detail)) {
    reject(Reason::OUT_OF_RANGE, k, in.id, out);
    return;
  }
  rx_counter_[k] = counter;
  rx_pending_[k] = {-1, 0};
  out.lost = lost;
  if (lost) lost_[k] += static_cast<uint64_t>(lost);
  accepted_[k] += 1;
}

uint64_t Codec::rejected_total() const {
  uint64_t n = 0;
  for (int k = 0; k < dbc::N_MESSAGES; ++k)
    for (int r = 0; r < static_cast<int>(Reason::N_REASONS); ++r)
      if (r != static_cast<int>(Reason::NOT_CONSUMED)) n += stats_[k][r];
  for (const auto& [key, c] : stats_unknown_) n += c;
  return n;
}

std::map<std::pair<std::string, std::string>, uint64_t> Codec::stats() const {
  std::map<std::pair<std::string, std::string>, uint64_t> out;
  for (int k = 0; k < dbc::N_MESSAGES; ++k)
    for (int r = 1; r < static_cast<int>(Reason::N_REASONS); ++r)
      if (stats_[k][r]) out[{dbc::MESSAGES[k].name, REASON_NAMES[r]}] += stats_[k][r];
  for (const auto& [key, c] : stats_unknown_) out[{hex_id(key.first), REASON_NAMES[static_cast<int>(key.second)]}] += c;
  return out;
}

std::map<std::string, Codec::AuthState> Codec::auth_state() const {
  std::map<std::string, AuthState> out;
  for (int k = 0; k < dbc::N_MESSAGES; ++k)
    if (fv_rx_[k]) {
      const auto& rx = *fv_rx_[k];
      out[dbc::MESSAGES[k].name] = {rx.synced(), rx.attack, rx.attacks, rx.failures, rx.trip};
    }
  return out;
}

}  // namespace hil
