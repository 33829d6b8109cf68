// python-can's udp_multicast datagrams (one msgpack map per frame, python-can's pack_message / unpack_message)
// to and from 24-byte frame records (frames.hpp): the codec of the compiled udp edge (udp_edge.hpp).
#pragma once
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>

#include "hil/frames.hpp"

namespace hil {

// A datagram python-can could not unpack into a Message (its recv raises CanOperationError there).
struct DatagramError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// What python-can's UdpMulticastBus.recv would do with one datagram.
enum class Datagram { ACCEPT, FILTERED, FD_DROPPED, MALFORMED };

// Decode one datagram (python-can's msgpack map) into `f`, as `Message(check=True, **map)` would take it:
// python-can's defaults for missing keys, its checks (ids, DLC vs data, remote/error/FD combinations), an
// unknown key or a value of the wrong type refused (python-can raises CanOperationError on those).
Datagram decode_datagram(const uint8_t* buf, size_t len, RawFrame* f);
// Encode `f` as python-can's pack_message does (the same bytes as msgpack.packb(..., use_bin_type=True)),
// appended to `out`; encode_datagram returns it alone.
void append_datagram(std::string& out, const RawFrame& f);
std::string encode_datagram(const RawFrame& f);

}  // namespace hil
