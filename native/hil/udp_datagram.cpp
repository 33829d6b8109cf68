// python-can's udp_multicast datagrams, compiled: one msgpack map per frame, as python-can's `pack_message` /
// `unpack_message` (can/interfaces/udp_multicast/utils.py) write and read them, via msgpack-c; the edge's codec
// (udp_edge.cpp), apart from its socket.
#include "hil/udp_datagram.hpp"

#include <msgpack.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

namespace hil {
namespace {

int append(void* data, const char* buf, size_t len) {
  static_cast<std::string*>(data)->append(buf, len);
  return 0;
}

void key(msgpack_packer* pk, const char* k) {
  const size_t n = std::strlen(k);
  msgpack_pack_str(pk, n);
  msgpack_pack_str_body(pk, k, n);
}

void boolean(msgpack_packer* pk, bool b) { b ? msgpack_pack_true(pk) : msgpack_pack_false(pk); }

// Python's truth value of a decoded object (python-can takes its flags as any truthy value)
bool truthy(const msgpack_object& o) {
  switch (o.type) {
    case MSGPACK_OBJECT_NIL: return false;
    case MSGPACK_OBJECT_BOOLEAN: return o.via.boolean;
    case MSGPACK_OBJECT_POSITIVE_INTEGER: return o.via.u64 != 0;
    case MSGPACK_OBJECT_NEGATIVE_INTEGER: return true;
    case MSGPACK_OBJECT_FLOAT32:
    case MSGPACK_OBJECT_FLOAT64: return o.via.f64 != 0.0;
    case MSGPACK_OBJECT_STR: return o.via.str.size != 0;
    case MSGPACK_OBJECT_BIN: return o.via.bin.size != 0;
    case MSGPACK_OBJECT_ARRAY: return o.via.array.size != 0;
    case MSGPACK_OBJECT_MAP: return o.via.map.size != 0;
    default: return true;
  }
}

// an integer as Python sees it (bool is an int); false when it is no integer
bool integer(const msgpack_object& o, int64_t* v) {
  switch (o.type) {
    case MSGPACK_OBJECT_BOOLEAN: *v = o.via.boolean ? 1 : 0; return true;
    case MSGPACK_OBJECT_POSITIVE_INTEGER:
      if (o.via.u64 > static_cast<uint64_t>(INT64_MAX)) *v = INT64_MAX; else *v = static_cast<int64_t>(o.via.u64);
      return true;
    case MSGPACK_OBJECT_NEGATIVE_INTEGER: *v = o.via.i64; return true;
    default: return false;
  }
}

bool is_key(const msgpack_object_str& s, const char* k) {
  return s.size == std::strlen(k) && std::memcmp(s.ptr, k, s.size) == 0;
}

// msgpack.unpackb(raw=False) decodes every str as UTF-8 and refuses one that is not
bool valid_utf8(const char* p, uint32_t n) {
  const auto* s = reinterpret_cast<const unsigned char*>(p);
  uint32_t i = 0;
  while (i < n) {
    const unsigned c = s[i];
    int len = c < 0x80 ? 1 : (c >> 5) == 6 ? 2 : (c >> 4) == 14 ? 3 : (c >> 3) == 30 ? 4 : 0;
    if (len == 0 || i + len > n) return false;
    uint32_t cp = len == 1 ? c : len == 2 ? c & 0x1F : len == 3 ? c & 0x0F : c & 0x07;
    for (int j = 1; j < len; ++j) {
      if ((s[i + j] & 0xC0) != 0x80) return false;
      cp = (cp << 6) | (s[i + j] & 0x3F);
    }
    static const uint32_t min_cp[5] = {0, 0, 0x80, 0x800, 0x10000};
    if (cp < min_cp[len] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return false;
    i += len;
  }
  return true;
}

// what msgpack.unpackb(raw=False) itself refuses: a str that is not UTF-8, a map key that is neither str nor
// bytes (strict_map_key), a timestamp extension (type -1) of the wrong length or with nanoseconds >= 1e9
bool python_decodes(const msgpack_object& o) {
  switch (o.type) {
    case MSGPACK_OBJECT_STR: return valid_utf8(o.via.str.ptr, o.via.str.size);
    case MSGPACK_OBJECT_ARRAY:
      for (uint32_t i = 0; i < o.via.array.size; ++i)
        if (!python_decodes(o.via.array.ptr[i])) return false;
      return true;
    case MSGPACK_OBJECT_MAP:
      for (uint32_t i = 0; i < o.via.map.size; ++i) {
        const auto& k = o.via.map.ptr[i].key;
        if (k.type != MSGPACK_OBJECT_STR && k.type != MSGPACK_OBJECT_BIN) return false;
        if (!python_decodes(k) || !python_decodes(o.via.map.ptr[i].val)) return false;
      }
      return true;
    case MSGPACK_OBJECT_EXT: {
      if (o.via.ext.type != -1) return true;
      const auto* d = reinterpret_cast<const unsigned char*>(o.via.ext.ptr);
      const uint32_t n = o.via.ext.size;
      if (n == 4) return true;
      if (n == 8) return ((uint32_t(d[0]) << 24 | uint32_t(d[1]) << 16 | uint32_t(d[2]) << 8 | d[3]) >> 2) < 1000000000u;
      if (n == 12) return (uint32_t(d[0]) << 24 | uint32_t(d[1]) << 16 | uint32_t(d[2]) << 8 | d[3]) < 1000000000u;
      return false;
    }
    default: return true;
  }
}

// bytearray(data) of python-can's Message: bytes, None, or an iterable of ints 0..255 (an int n: n zeros)
bool data_of(const msgpack_object& o, std::vector<uint8_t>* out) {
  out->clear();
  int64_t n = 0;
  switch (o.type) {
    case MSGPACK_OBJECT_NIL: return true;
    case MSGPACK_OBJECT_BIN: out->assign(o.via.bin.ptr, o.via.bin.ptr + o.via.bin.size); return true;
    case MSGPACK_OBJECT_ARRAY:
      for (uint32_t i = 0; i < o.via.array.size; ++i) {
        if (!integer(o.via.array.ptr[i], &n) || n < 0 || n > 255) return false;
        out->push_back(static_cast<uint8_t>(n));
      }
      return true;
    case MSGPACK_OBJECT_MAP: return o.via.map.size == 0;  // bytearray({}); a key (str or bytes) is no int
    case MSGPACK_OBJECT_POSITIVE_INTEGER:
    case MSGPACK_OBJECT_BOOLEAN:
      integer(o, &n);
      if (n > 4096) return false;  // longer than any datagram could carry
      out->assign(static_cast<size_t>(n), 0);
      return true;
    default: return false;
  }
}

}  // namespace

void append_datagram(std::string& out, const RawFrame& f) {
  msgpack_packer pk;
  msgpack_packer_init(&pk, &out, append);
  const bool remote = f.flags & FRAME_REMOTE;
  const unsigned n = remote ? 0 : std::min<unsigned>(f.dlc, 8);  // hil.frames.unpack: data[:dlc]
  msgpack_pack_map(&pk, 11);
  key(&pk, "timestamp"), msgpack_pack_double(&pk, f.t);
  key(&pk, "arbitration_id"), msgpack_pack_uint32(&pk, f.id);
  key(&pk, "is_extended_id"), boolean(&pk, f.flags & FRAME_EXTENDED);
  key(&pk, "is_remote_frame"), boolean(&pk, remote);
  key(&pk, "is_error_frame"), boolean(&pk, f.flags & FRAME_ERROR);
  key(&pk, "channel"), msgpack_pack_nil(&pk);
  key(&pk, "dlc"), msgpack_pack_uint32(&pk, f.dlc);
  key(&pk, "data"), msgpack_pack_bin(&pk, n), msgpack_pack_bin_body(&pk, f.data, n);
  key(&pk, "is_fd"), boolean(&pk, f.flags & FRAME_FD);
  key(&pk, "bitrate_switch"), msgpack_pack_false(&pk);
  key(&pk, "error_state_indicator"), msgpack_pack_false(&pk);
}

std::string encode_datagram(const RawFrame& f) {
  std::string out;
  append_datagram(out, f);
  return out;
}

Datagram decode_datagram(const uint8_t* buf, size_t len, RawFrame* f) {
  msgpack_unpacked u;
  msgpack_unpacked_init(&u);
  size_t off = 0;
  const auto rc = msgpack_unpack_next(&u, reinterpret_cast<const char*>(buf), len, &off);
  struct Guard {
    msgpack_unpacked* u;
    ~Guard() { msgpack_unpacked_destroy(u); }
  } guard{&u};
  if (rc != MSGPACK_UNPACK_SUCCESS || off != len || u.data.type != MSGPACK_OBJECT_MAP) return Datagram::MALFORMED;
  if (!python_decodes(u.data)) return Datagram::MALFORMED;
  // python-can's Message defaults
  int64_t id = 0;
  bool dlc_given = false, dlc_int = false;
  double dlc = 0.0;  // Message._check compares it as a number (an int or a float, NaN included)
  bool ext = true, remote = false, error = false, fd = false, brs = false, esi = false;
  const msgpack_object* data = nullptr;
  const auto& map = u.data.via.map;
  for (uint32_t i = 0; i < map.size; ++i) {
    const auto& k = map.ptr[i].key;
    const auto& v = map.ptr[i].val;
    if (k.type != MSGPACK_OBJECT_STR) return Datagram::MALFORMED;  // Message(**d): keywords are strings
    const auto& s = k.via.str;
    if (is_key(s, "timestamp") || is_key(s, "channel") || is_key(s, "is_rx")) continue;  // replaced, any
    if (is_key(s, "arbitration_id")) {
      if (!integer(v, &id)) return Datagram::MALFORMED;
    } else if (is_key(s, "dlc")) {
      int64_t n = 0;
      dlc_given = v.type != MSGPACK_OBJECT_NIL;
      if (v.type == MSGPACK_OBJECT_FLOAT32 || v.type == MSGPACK_OBJECT_FLOAT64) dlc = v.via.f64;
      else if (integer(v, &n)) dlc = static_cast<double>(n), dlc_int = true;
      else if (dlc_given) return Datagram::MALFORMED;
    } else if (is_key(s, "data")) {
      data = &v;
    } else if (is_key(s, "is_extended_id")) {
      ext = truthy(v);
    } else if (is_key(s, "is_remote_frame")) {
      remote = truthy(v);
    } else if (is_key(s, "is_error_frame")) {
      error = truthy(v);
    } else if (is_key(s, "is_fd")) {
      fd = truthy(v);
    } else if (is_key(s, "bitrate_switch")) {
      brs = truthy(v);
    } else if (is_key(s, "error_state_indicator")) {
      esi = truthy(v);
    } else {
      return Datagram::MALFORMED;  // an unexpected keyword argument (or "check" twice)
    }
  }
  std::vector<uint8_t> bytes;
  if (!remote && data != nullptr && !data_of(*data, &bytes)) return Datagram::MALFORMED;
  if (!dlc_given) dlc = static_cast<double>(bytes.size());
  // Message._check (its order does not matter: any failure refuses the datagram)
  if (remote && (error || fd)) return Datagram::MALFORMED;
  if (id < 0 || (ext && id >= 0x20000000) || (!ext && id >= 0x800)) return Datagram::MALFORMED;
  if (dlc < 0 || dlc > (fd ? 64 : 8)) return Datagram::MALFORMED;
  if (!remote && dlc != static_cast<double>(bytes.size())) return Datagram::MALFORMED;
  if (!fd && (brs || esi)) return Datagram::MALFORMED;
  if (fd) return Datagram::FD_DROPPED;  // the bus is opened with fd=False
  *f = RawFrame{};
  f->id = static_cast<uint32_t>(id);
  // hil.frames.pack: len(data), or a remote frame's dlc (which must then be an int: a record holds a byte)
  if (remote && dlc_given && !dlc_int) return Datagram::MALFORMED;
  f->dlc = remote ? static_cast<uint8_t>(dlc_given ? dlc : 0) : static_cast<uint8_t>(std::min<size_t>(bytes.size(), 8));
  f->flags = (ext ? FRAME_EXTENDED : 0) | (remote ? FRAME_REMOTE : 0) | (error ? FRAME_ERROR : 0);
  std::memcpy(f->data, bytes.data(), std::min<size_t>(bytes.size(), 8));
  return Datagram::ACCEPT;
}

}  // namespace hil
