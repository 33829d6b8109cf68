// hil._native.UdpEdge: the compiled udp_multicast edge's Python face (hil/udp_edge.py wraps it as a python-can
// bus). recv waits with the GIL released and runs Python's signal handlers on EINTR (as select does, PEP 475).
#include <Python.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <algorithm>
#include <optional>
#include <system_error>
#include <vector>

#include "hil/udp_edge.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

[[noreturn]] void raise_os_error(int err) {
  errno = err;
  PyErr_SetFromErrno(PyExc_OSError);
  throw nb::python_error();
}

nb::bytes record(const hil::RawFrame& f) { return nb::bytes(reinterpret_cast<const char*>(&f), sizeof f); }

double now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// reader mode (UdpEdge::start_reader): the frames come from the edge's own thread; waited for in slices of
// 50 ms, so a signal's handler runs within one
nb::object take_frame(hil::UdpEdge& e, std::optional<double> timeout) {
  const double deadline = timeout ? now() + *timeout : 0.0;
  for (;;) {
    const double slice = timeout ? std::min(std::max(deadline - now(), 0.0), 0.05) : 0.05;
    hil::RawFrame f;
    int r;
    {
      nb::gil_scoped_release release;
      r = e.take(&f, slice);
    }
    if (r == 1) {
      if (f.flags == hil::UdpEdge::MALFORMED_MARK) throw hil::DatagramError("could not unpack received message");
      return record(f);
    }
    if (r < 0) raise_os_error(-r);
    if (PyErr_CheckSignals() != 0) throw nb::python_error();
    if (timeout && now() >= deadline) return nb::none();
  }
}

nb::object recv_frame(hil::UdpEdge& e, std::optional<double> timeout) {
  if (e.threaded()) return take_frame(e, timeout);
  const double deadline = timeout ? now() + *timeout : 0.0;
  for (;;) {
    if (e.pending()) {
      const hil::RawFrame f = e.pop();
      if (f.flags == hil::UdpEdge::MALFORMED_MARK) throw hil::DatagramError("could not unpack received message");
      return record(f);
    }
    if (const int err = e.drain()) raise_os_error(err);
    if (e.pending()) continue;
    const double remaining = timeout ? deadline - now() : -1.0;
    if (timeout && remaining <= 0.0) return nb::none();
    int w;
    {
      nb::gil_scoped_release release;
      w = e.wait(remaining);
    }
    if (w == EINTR) {
      if (PyErr_CheckSignals() != 0) throw nb::python_error();
      continue;
    }
    if (w) raise_os_error(w);
  }
}

// recv_frame's first frame (its wait, its errors), then every frame already arrived up to the end of the batch
// (UdpEdge::ends_batch), as one blob of records. A malformed datagram after the first frame ends the batch before
// it: the next call raises for it, where a frame-by-frame receive would.
nb::object recv_batch(hil::UdpEdge& e, std::optional<double> timeout, int64_t stop_id) {
  nb::object first = recv_frame(e, timeout);
  if (first.is_none()) return first;
  hil::RawFrame f;
  std::memcpy(&f, nb::cast<nb::bytes>(first).c_str(), sizeof f);
  if (hil::UdpEdge::ends_batch(f, stop_id)) return first;
  thread_local std::vector<hil::RawFrame> batch;  // kept across calls: a step's receive allocates nothing
  batch.assign(1, f);
  if (e.threaded()) {
    e.take_more(batch, stop_id);  // what the reader has queued
  } else {
    for (;;) {
      if (!e.pending() && (e.drain() != 0 || !e.pending())) break;  // a failing socket: raised by the next call
      if (e.front().flags == hil::UdpEdge::MALFORMED_MARK) break;
      batch.push_back(e.pop());
      if (hil::UdpEdge::ends_batch(batch.back(), stop_id)) break;
    }
  }
  return nb::bytes(reinterpret_cast<const char*>(batch.data()), batch.size() * sizeof(hil::RawFrame));
}

}  // namespace

void bind_udp_edge(nb::module_& m) {
  nb::exception<hil::DatagramError>(m, "DatagramError", PyExc_ValueError);
  m.def(
      "encode_datagram",
      [](nb::bytes rec) {
        if (rec.size() != sizeof(hil::RawFrame)) throw nb::value_error("one 24-byte frame record");
        hil::RawFrame f;
        std::memcpy(&f, rec.c_str(), sizeof f);
        const std::string d = hil::encode_datagram(f);
        return nb::bytes(d.data(), d.size());
      },
      "record"_a, "The datagram python-can's udp_multicast sends for this record (hil.frames).");
  m.def(
      "decode_datagram",
      [](nb::bytes d) -> nb::object {
        hil::RawFrame f;
        switch (hil::decode_datagram(reinterpret_cast<const uint8_t*>(d.c_str()), d.size(), &f)) {
          case hil::Datagram::ACCEPT: return record(f);
          case hil::Datagram::FD_DROPPED: return nb::str("fd");
          default: return nb::none();
        }
      },
      "datagram"_a, "A datagram as python-can would take it: its record, 'fd' (dropped), or None (malformed).");

  nb::class_<hil::UdpEdge>(m, "UdpEdge")
      .def(
          "__init__",
          [](hil::UdpEdge* self, const std::string& group, int port, int hop_limit, int rcvbuf,
             std::optional<std::vector<uint32_t>> ids) {
            try {
              new (self) hil::UdpEdge(group, port, hop_limit, rcvbuf, ids.value_or(std::vector<uint32_t>{}),
                                      ids.has_value());
            } catch (const std::system_error& exc) {
              errno = exc.code().value();
              PyErr_SetFromErrnoWithFilename(PyExc_OSError, exc.what());
              throw nb::python_error();
            }
          },
          "group"_a, "port"_a, "hop_limit"_a, "rcvbuf"_a, "ids"_a.none())
      .def("fileno", &hil::UdpEdge::fileno)
      .def("close", &hil::UdpEdge::close)
      .def_prop_ro("closed", &hil::UdpEdge::closed)
      .def(
          "send",
          [](hil::UdpEdge& e, nb::bytes blob) {
            const size_t n = blob.size() / sizeof(hil::RawFrame);
            if (blob.size() % sizeof(hil::RawFrame)) throw nb::value_error("frame records are 24 bytes each");
            std::vector<hil::RawFrame> frames(n);
            if (n) std::memcpy(frames.data(), blob.c_str(), blob.size());
            int first_errno = 0, failed = 0;
            const int sent = e.send(frames.data(), static_cast<int>(n), &first_errno, &failed);
            return nb::make_tuple(sent, failed, first_errno);
          },
          "records"_a, "Send the records, one datagram each: (sent, failed, errno of the first failure or 0, -1 "
          "for an FD frame).")
      .def("recv", &recv_frame, "timeout"_a.none(),
           "The next accepted frame's record, or None at the timeout (None: wait forever); DatagramError for a "
           "datagram python-can would not unpack, OSError when the socket fails.")
      .def("recv_batch", &recv_batch, "timeout"_a.none(), "stop_id"_a,
           "recv, then every frame already arrived up to and including the first of id `stop_id` or an error "
           "frame, as one blob of records (None at the timeout).")
      .def("start_reader", &hil::UdpEdge::start_reader,
           "Drain the socket on a thread of the edge's own from now on (no frame waits for the GIL).")
      .def_prop_ro("threaded", &hil::UdpEdge::threaded)
      .def("stats", [](hil::UdpEdge& e) {
        const auto c = e.counters();
        nb::dict d;
        d["datagrams"] = c.datagrams, d["accepted"] = c.accepted, d["filtered"] = c.filtered;
        d["fd_dropped"] = c.fd_dropped, d["malformed"] = c.malformed;
        return d;
      });
}
