// python-can's udp_multicast bus, compiled (mirrors hil/udp_edge.py; see udp_edge.hpp for why).
#include "hil/udp_edge.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <poll.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <ctime>
#include <stdexcept>
#include <system_error>

namespace hil {

UdpEdge::UdpEdge(const std::string& group, int port, int hop_limit, int rcvbuf, const std::vector<uint32_t>& ids,
                 bool filter)
    : filter_(filter),
      ids_(ids),
      rx_(static_cast<size_t>(BATCH) * MAX_BUFFER),
      ctl_(BATCH * CMSG_SPACE(sizeof(timespec))),
      rx_hdr_(BATCH),
      rx_iov_(BATCH) {
  std::sort(ids_.begin(), ids_.end());
  in6_addr a6{};
  in_addr a4{};
  if (inet_pton(AF_INET, group.c_str(), &a4) == 1) {
    v6_ = false;
  } else if (inet_pton(AF_INET6, group.c_str(), &a6) == 1) {
    v6_ = true;
  } else {
    throw std::invalid_argument(group + " is not an IP address");
  }
  fd_ = ::socket(v6_ ? AF_INET6 : AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  if (fd_ < 0) throw std::system_error(errno, std::generic_category(), "socket");
  auto fail = [this](const char* what) {
    const int e = errno;
    ::close(fd_);
    fd_ = -1;
    throw std::system_error(e, std::generic_category(), what);
  };
  // the options python-can's GeneralPurposeUdpMulticastBus sets, in its order
  const unsigned hops = static_cast<unsigned>(hop_limit);
  if (v6_ ? setsockopt(fd_, IPPROTO_IPV6, IPV6_MULTICAST_HOPS, &hops, sizeof hops)
          : setsockopt(fd_, IPPROTO_IP, IP_MULTICAST_TTL, &hops, sizeof hops))
    fail("multicast hop limit");
  const int one = 1;
  if (setsockopt(fd_, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one)) fail("SO_REUSEADDR");
  if (setsockopt(fd_, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one)) fail("SO_REUSEPORT");
  if (setsockopt(fd_, SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one)) fail("SO_TIMESTAMPNS");
  if (rcvbuf > 0 && setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf)) fail("SO_RCVBUF");
  if (v6_) {
    sockaddr_in6 any{};
    any.sin6_family = AF_INET6;
    any.sin6_port = htons(static_cast<uint16_t>(port));
    any.sin6_addr = in6addr_any;
    if (bind(fd_, reinterpret_cast<sockaddr*>(&any), sizeof any)) fail("bind");
    ipv6_mreq req{};
    req.ipv6mr_multiaddr = a6;
    req.ipv6mr_interface = 0;
    if (setsockopt(fd_, IPPROTO_IPV6, IPV6_JOIN_GROUP, &req, sizeof req)) fail("IPV6_JOIN_GROUP");
    auto* d = reinterpret_cast<sockaddr_in6*>(&dest_);
    d->sin6_family = AF_INET6;
    d->sin6_port = htons(static_cast<uint16_t>(port));
    d->sin6_addr = a6;
    dest_len_ = sizeof(sockaddr_in6);
  } else {
    sockaddr_in any{};
    any.sin_family = AF_INET;
    any.sin_port = htons(static_cast<uint16_t>(port));
    any.sin_addr.s_addr = htonl(INADDR_ANY);
    if (bind(fd_, reinterpret_cast<sockaddr*>(&any), sizeof any)) fail("bind");
    ip_mreq req{};
    req.imr_multiaddr = a4;
    req.imr_interface.s_addr = htonl(INADDR_ANY);
    if (setsockopt(fd_, IPPROTO_IP, IP_ADD_MEMBERSHIP, &req, sizeof req)) fail("IP_ADD_MEMBERSHIP");
    auto* d = reinterpret_cast<sockaddr_in*>(&dest_);
    d->sin_family = AF_INET;
    d->sin_port = htons(static_cast<uint16_t>(port));
    d->sin_addr = a4;
    dest_len_ = sizeof(sockaddr_in);
  }
  queue_.reserve(BATCH);
}

UdpEdge::~UdpEdge() { close(); }

void UdpEdge::close() {
  if (threaded_ && reader_.joinable()) {
    {
      std::lock_guard<std::mutex> lk(mu_);
      stop_ = true;
    }
    reader_.join();  // within one wait slice (20 ms)
  }
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

void UdpEdge::start_reader() {
  if (threaded_ || fd_ < 0) return;
  threaded_ = true;
  reader_ = std::thread([this] { read_loop(); });
}

void UdpEdge::read_loop() {
  for (;;) {
    const int w = wait(0.020);
    bool full;
    {
      std::lock_guard<std::mutex> lk(mu_);
      if (stop_) return;
      const uint64_t before = datagrams;
      const int err = (w != 0 && w != EINTR) ? w : drain();
      if (err != 0) {
        reader_err_ = err;
        cv_.notify_all();
        return;
      }
      if (pending()) cv_.notify_all();
      full = datagrams - before >= static_cast<uint64_t>(MAX_ROUNDS * BATCH);
    }
    // then a pause, unless that drain took all it could: woken by every datagram, this thread would be a third
    // one scheduled several times a lockstep step between the two processes whose lockstep is the run (the
    // reason hil.bench.buslog reads in batches); the datagrams wait in the socket's queue meanwhile, with the
    // kernel's receive times
    if (!full) std::this_thread::sleep_for(std::chrono::microseconds(READER_PAUSE_US));
  }
}

int UdpEdge::take(RawFrame* f, double timeout_s) {
  std::unique_lock<std::mutex> lk(mu_);
  auto ready = [this] { return pending() || reader_err_ != 0; };
  if (!ready() && timeout_s > 0) cv_.wait_for(lk, std::chrono::duration<double>(timeout_s), ready);
  if (pending()) {
    *f = pop();
    return 1;
  }
  return reader_err_ != 0 ? -reader_err_ : 0;
}

void UdpEdge::take_more(std::vector<RawFrame>& out, int64_t stop_id) {
  std::lock_guard<std::mutex> lk(mu_);
  while (pending() && front().flags != MALFORMED_MARK) {
    out.push_back(pop());
    if (ends_batch(out.back(), stop_id)) return;
  }
}

UdpEdge::Counters UdpEdge::counters() {
  std::unique_lock<std::mutex> lk(mu_, std::defer_lock);
  if (threaded_) lk.lock();
  return {datagrams, accepted, filtered, fd_dropped, malformed};
}

bool UdpEdge::admits(const RawFrame& f) const {
  if (!filter_) return true;
  return !(f.flags & FRAME_EXTENDED) && std::binary_search(ids_.begin(), ids_.end(), f.id);
}

int UdpEdge::send(const RawFrame* frames, int n, int* first_errno, int* failed) {
  *first_errno = 0;
  *failed = 0;
  if (fd_ < 0) {
    *first_errno = EBADF, *failed = n;
    return 0;
  }
  // the reason of the first refused frame, in frame order (-1: refused before the socket, an FD frame)
  int first_index = n;
  auto refuse = [&](int i, int err) {
    ++*failed;
    if (i < first_index) first_index = i, *first_errno = err;
  };
  // encode all first, then point one mmsghdr at each datagram (tx_ does not move once they are taken); the
  // buffers are members, kept across calls: a step's send allocates nothing once they have grown
  tx_start_.assign(static_cast<size_t>(n) + 1, 0);
  tx_index_.clear();
  tx_.clear();
  for (int i = 0; i < n; ++i) {
    tx_start_[i] = tx_.size();
    if (frames[i].flags & FRAME_FD) {
      refuse(i, -1);  // python-can: "cannot send FD message over bus with CAN FD disabled"
    } else {
      append_datagram(tx_, frames[i]);
      tx_index_.push_back(i);
    }
    tx_start_[i + 1] = tx_.size();
  }
  auto& iov = tx_iov_;
  auto& hdr = tx_hdr_;
  const auto& index = tx_index_;
  iov.resize(index.size());
  hdr.resize(index.size());
  for (size_t j = 0; j < index.size(); ++j) {
    const int i = index[j];
    iov[j].iov_base = &tx_[tx_start_[i]];
    iov[j].iov_len = tx_start_[i + 1] - tx_start_[i];
    hdr[j] = mmsghdr{};
    hdr[j].msg_hdr.msg_name = &dest_;
    hdr[j].msg_hdr.msg_namelen = dest_len_;
    hdr[j].msg_hdr.msg_iov = &iov[j];
    hdr[j].msg_hdr.msg_iovlen = 1;
  }
  int sent = 0;
  size_t k = 0;
  while (k < hdr.size()) {
    const int r = sendmmsg(fd_, &hdr[k], static_cast<unsigned>(hdr.size() - k), 0);
    if (r < 0) {
      if (errno == EINTR) continue;
      refuse(index[k], errno);  // this datagram is refused: counted, and the rest still go
      ++k;
      continue;
    }
    sent += r;
    k += static_cast<size_t>(r);
  }
  return sent;
}

int UdpEdge::drain() {
  if (fd_ < 0) return EBADF;
  auto& hdr = rx_hdr_;  // members, sized BATCH at construction: a receive allocates nothing
  auto& iov = rx_iov_;
  const size_t cs = CMSG_SPACE(sizeof(timespec));
  for (int round = 0; round < MAX_ROUNDS; ++round) {  // bounded: a flood cannot keep one call from returning
    for (int i = 0; i < BATCH; ++i) {
      iov[i] = {&rx_[static_cast<size_t>(i) * MAX_BUFFER], MAX_BUFFER};
      hdr[i] = mmsghdr{};
      hdr[i].msg_hdr.msg_iov = &iov[i];
      hdr[i].msg_hdr.msg_iovlen = 1;
      hdr[i].msg_hdr.msg_control = &ctl_[i * cs];
      hdr[i].msg_hdr.msg_controllen = cs;
    }
    const int r = recvmmsg(fd_, hdr.data(), BATCH, MSG_DONTWAIT, nullptr);
    if (r < 0) {
      if (errno == EINTR) continue;
      return (errno == EAGAIN || errno == EWOULDBLOCK) ? 0 : errno;
    }
    for (int i = 0; i < r; ++i) {
      ++datagrams;
      RawFrame f{};
      const auto verdict = decode_datagram(&rx_[static_cast<size_t>(i) * MAX_BUFFER], hdr[i].msg_len, &f);
      if (verdict == Datagram::MALFORMED || (hdr[i].msg_hdr.msg_flags & MSG_TRUNC)) {
        ++malformed;
        RawFrame mark{};
        mark.flags = MALFORMED_MARK;
        queue_.push_back(mark);
        continue;
      }
      if (verdict == Datagram::FD_DROPPED) {
        ++fd_dropped;
        continue;
      }
      if (!admits(f)) {
        ++filtered;
        continue;
      }
      // the kernel's receive time, as python-can reads it: seconds + nanoseconds * 1e-9
      for (cmsghdr* c = CMSG_FIRSTHDR(&hdr[i].msg_hdr); c != nullptr; c = CMSG_NXTHDR(&hdr[i].msg_hdr, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_TIMESTAMPNS) {
          timespec ts;
          std::memcpy(&ts, CMSG_DATA(c), sizeof ts);
          f.t = static_cast<double>(ts.tv_sec) + static_cast<double>(ts.tv_nsec) * 1.0e-9;
        }
      }
      ++accepted;
      queue_.push_back(f);
    }
    if (r < BATCH) return 0;
  }
  return 0;
}

int UdpEdge::wait(double timeout_s) const {
  if (fd_ < 0) return EBADF;
  pollfd p{fd_, POLLIN, 0};
  timespec ts{};
  timespec* tp = nullptr;
  if (timeout_s >= 0) {
    const double s = std::floor(timeout_s);
    ts.tv_sec = static_cast<time_t>(s);
    ts.tv_nsec = static_cast<long>((timeout_s - s) * 1e9);
    tp = &ts;
  }
  const int r = ppoll(&p, 1, tp, nullptr);
  if (r < 0) return errno;
  return 0;
}

}  // namespace hil
