// python-can's udp_multicast bus, compiled (mirrors hil/udp_edge.py): the same socket, the same datagrams
// (one msgpack map per frame, python-can's `pack_message`, via msgpack-c), so python-can nodes on the group
// (the bench's tap, a console, candump-like tools) see no difference. What it saves is the interpreter: a
// step's frames leave in one sendmmsg and arrive in one recvmmsg, decoded and filtered here, and cross to
// Python as 24-byte records (frames.hpp) instead of one python-can Message each.
#pragma once
#include <netinet/in.h>
#include <sys/socket.h>

#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "hil/frames.hpp"
#include "hil/udp_datagram.hpp"

namespace hil {

class UdpEdge {
 public:
  // group: an IPv4 or IPv6 multicast address; ids: the standard ids to deliver (python-can's exact-match
  // filters, hil.bus.filters_for), all when `filter` is false.
  UdpEdge(const std::string& group, int port, int hop_limit, int rcvbuf, const std::vector<uint32_t>& ids,
          bool filter);
  ~UdpEdge();
  UdpEdge(const UdpEdge&) = delete;
  UdpEdge& operator=(const UdpEdge&) = delete;

  int fileno() const { return fd_; }
  bool closed() const { return fd_ < 0; }
  void close();

  // Send n frames, one datagram each, in as few sendmmsg calls as the kernel takes. A datagram the socket
  // refuses is skipped (the rest still go, as a loop of python-can sends would); returns the number sent,
  // with the first failure's errno in *first_errno (0 when all went) and the count of failures in *failed.
  int send(const RawFrame* frames, int n, int* first_errno, int* failed);

  // Take what has arrived without waiting (at most MAX_ROUNDS * BATCH datagrams); the datagrams go through
  // decode_datagram into the queue. Returns 0, or an errno (the socket failed).
  int drain();
  // Wait until the socket is readable or `timeout_s` passed (< 0: forever): 0 readable or timed out,
  // EINTR when a signal came (the caller runs Python's handlers and calls again), or another errno.
  int wait(double timeout_s) const;

  // The queue drain fills, in arrival order: accepted frames, and MALFORMED_MARK entries where a datagram
  // could not be decoded (python-can raises there, at that point of the stream).
  static constexpr uint8_t MALFORMED_MARK = 0xFF;
  bool pending() const { return head_ < queue_.size(); }
  const RawFrame& front() const { return queue_[head_]; }  // the next pop(), while pending()
  RawFrame pop() {
    const RawFrame f = queue_[head_++];
    if (head_ == queue_.size()) {
      queue_.clear(), head_ = 0;
    } else if (head_ >= 4096 && 2 * head_ >= queue_.size()) {  // a reader thread keeps it from emptying
      queue_.erase(queue_.begin(), queue_.begin() + static_cast<std::ptrdiff_t>(head_)), head_ = 0;
    }
    return f;
  }

  // Reader mode: a thread of the edge's own drains the socket as datagrams arrive, at most once every
  // READER_PAUSE_US (no GIL, no Python), so a consumer on a Python thread that waits behind the GIL for a while
  // loses nothing (the bench's CAN log: at 6x real time ~40 000 frames a second would fill a 4 MB receive queue
  // in about 0.1 s), and the thread is not woken by each of a lockstep step's bursts. After start_reader,
  // frames come from take() only.
  void start_reader();
  bool threaded() const { return threaded_; }
  // The next frame, waiting up to timeout_s: 1 (in *f), 0 (none yet), or -errno when the reader's socket failed.
  int take(RawFrame* f, double timeout_s);
  // A batch (hil.udp_edge.UdpEdgeBus.recv_records) ends at a frame of the id its runner's cycle waits for and at an
  // error frame; take_more appends to `out` the frames the reader has queued, up to the end of the batch and not
  // past a malformed datagram's mark (which the next take reports).
  static bool ends_batch(const RawFrame& f, int64_t stop_id) {
    return (f.flags & FRAME_ERROR) || static_cast<int64_t>(f.id) == stop_id;
  }
  void take_more(std::vector<RawFrame>& out, int64_t stop_id);
  struct Counters {
    uint64_t datagrams, accepted, filtered, fd_dropped, malformed;
  };
  Counters counters();

  // counters
  uint64_t datagrams = 0, accepted = 0, filtered = 0, fd_dropped = 0, malformed = 0;

 private:
  static constexpr int BATCH = 64;       // datagrams one recvmmsg takes
  static constexpr int MAX_ROUNDS = 4;   // recvmmsg calls one drain makes at most
  static constexpr int READER_PAUSE_US = 1000;  // the reader's pause after a drain (~40 frames at 6x real time)
  static constexpr int MAX_BUFFER = 4096;  // python-can's max_buffer
  bool admits(const RawFrame& f) const;

  int fd_ = -1;
  bool v6_ = false;
  sockaddr_storage dest_{};
  socklen_t dest_len_ = 0;
  bool filter_ = false;
  std::vector<uint32_t> ids_;  // sorted
  std::vector<RawFrame> queue_;
  size_t head_ = 0;
  std::vector<uint8_t> rx_;    // BATCH * MAX_BUFFER
  std::vector<uint8_t> ctl_;   // BATCH control buffers (SO_TIMESTAMPNS)
  std::vector<mmsghdr> rx_hdr_;  // BATCH of them, pointing into rx_ and ctl_
  std::vector<iovec> rx_iov_;
  std::string tx_;             // encoded datagrams of one send
  std::vector<size_t> tx_start_;  // where each frame's datagram starts in tx_
  std::vector<int> tx_index_;     // the frames that go to the socket (an FD frame does not)
  std::vector<iovec> tx_iov_;
  std::vector<mmsghdr> tx_hdr_;
  // reader mode
  void read_loop();
  bool threaded_ = false;
  bool stop_ = false;  // under mu_
  int reader_err_ = 0;  // under mu_
  std::mutex mu_;
  std::condition_variable cv_;
  std::thread reader_;
};

}  // namespace hil
