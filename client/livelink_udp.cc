#include "client/livelink_udp.h"

#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace undriven {
namespace {

void PutU32(uint32_t v, std::string* out) {
  for (int shift = 24; shift >= 0; shift -= 8)
    out->push_back(static_cast<char>((v >> shift) & 0xff));
}
void PutI32(int32_t v, std::string* out) { PutU32(static_cast<uint32_t>(v), out); }
void PutF32(float v, std::string* out) {
  uint32_t bits;
  std::memcpy(&bits, &v, sizeof bits);
  PutU32(bits, out);
}

}  // namespace

const std::array<const char*, kLiveLinkFaceValues>& LiveLinkFaceOrder() {
  static const std::array<const char*, kLiveLinkFaceValues> kOrder = {
      "EyeBlinkLeft",
      "EyeLookDownLeft",
      "EyeLookInLeft",
      "EyeLookOutLeft",
      "EyeLookUpLeft",
      "EyeSquintLeft",
      "EyeWideLeft",
      "EyeBlinkRight",
      "EyeLookDownRight",
      "EyeLookInRight",
      "EyeLookOutRight",
      "EyeLookUpRight",
      "EyeSquintRight",
      "EyeWideRight",
      "JawForward",
      "JawRight",
      "JawLeft",
      "JawOpen",
      "MouthClose",
      "MouthFunnel",
      "MouthPucker",
      "MouthRight",
      "MouthLeft",
      "MouthSmileLeft",
      "MouthSmileRight",
      "MouthFrownLeft",
      "MouthFrownRight",
      "MouthDimpleLeft",
      "MouthDimpleRight",
      "MouthStretchLeft",
      "MouthStretchRight",
      "MouthRollLower",
      "MouthRollUpper",
      "MouthShrugLower",
      "MouthShrugUpper",
      "MouthPressLeft",
      "MouthPressRight",
      "MouthLowerDownLeft",
      "MouthLowerDownRight",
      "MouthUpperUpLeft",
      "MouthUpperUpRight",
      "BrowDownLeft",
      "BrowDownRight",
      "BrowInnerUp",
      "BrowOuterUpLeft",
      "BrowOuterUpRight",
      "CheekPuff",
      "CheekSquintLeft",
      "CheekSquintRight",
      "NoseSneerLeft",
      "NoseSneerRight",
      "TongueOut",
      "HeadYaw",
      "HeadPitch",
      "HeadRoll",
      "LeftEyeYaw",
      "LeftEyePitch",
      "LeftEyeRoll",
      "RightEyeYaw",
      "RightEyePitch",
      "RightEyeRoll",
  };
  return kOrder;
}

std::string DefaultLiveLinkDeviceId(const std::string& subject) {
  char host[256] = {};
  if (gethostname(host, sizeof(host) - 1) != 0) host[0] = '\0';
  const std::string name = absl::StrCat("undriven live link face\n", host, "\n", subject);
  // Two 64-bit FNV-1a hashes with different offsets: 128 bits.
  auto fnv = [&](uint64_t h) {
    for (unsigned char c : name) h = (h ^ c) * 0x100000001b3ull;
    return h;
  };
  const uint64_t hi = fnv(0xcbf29ce484222325ull), lo = fnv(0x84222325cbf29ce4ull);
  unsigned char b[16];
  for (int i = 0; i < 8; ++i) {
    b[i] = static_cast<unsigned char>(hi >> (56 - 8 * i));
    b[8 + i] = static_cast<unsigned char>(lo >> (56 - 8 * i));
  }
  b[6] = static_cast<unsigned char>((b[6] & 0x0f) | 0x50);  // version 5
  b[8] = static_cast<unsigned char>((b[8] & 0x3f) | 0x80);  // RFC 4122 variant
  static constexpr char kHex[] = "0123456789ABCDEF";
  std::string id;
  for (int i = 0; i < 16; ++i) {
    if (i == 4 || i == 6 || i == 8 || i == 10) id += '-';
    id += kHex[b[i] >> 4];
    id += kHex[b[i] & 15];
  }
  return id;
}

bool IsUuidShaped(const std::string& id) {
  if (id.size() != 36) return false;
  for (size_t i = 0; i < id.size(); ++i) {
    const bool dash = i == 8 || i == 13 || i == 18 || i == 23;
    if (dash ? id[i] != '-' : !absl::ascii_isxdigit(static_cast<unsigned char>(id[i])))
      return false;
  }
  return true;
}

absl::StatusOr<std::string> EncodeLiveLinkFacePacket(const LiveLinkFaceFrame& f) {
  constexpr size_t kMaxName = 256;
  for (const auto* s : {&f.device_id, &f.subject}) {
    if (s->empty() || s->size() > kMaxName) {
      return absl::InvalidArgumentError(absl::StrCat(s == &f.subject ? "subject" : "device id",
                                                     " must be 1..", kMaxName, " bytes, got ",
                                                     s->size()));
    }
  }
  std::string out;
  out.reserve(1 + 8 + f.device_id.size() + f.subject.size() + 16 + 1 + 4 * kLiveLinkFaceValues);
  out.push_back(static_cast<char>(kLiveLinkFacePacketVersion));
  PutI32(static_cast<int32_t>(f.device_id.size()), &out);
  out += f.device_id;
  PutI32(static_cast<int32_t>(f.subject.size()), &out);
  out += f.subject;
  PutI32(f.frame, &out);
  PutF32(f.subframe, &out);
  PutI32(f.fps_numerator, &out);
  PutI32(f.fps_denominator, &out);
  out.push_back(static_cast<char>(kLiveLinkFaceValues));
  for (float v : f.values) PutF32(v, &out);
  return out;
}

absl::StatusOr<std::array<int, kLiveLinkFaceValues>> LiveLinkFaceMapping(
    const std::vector<std::string>& names) {
  std::array<int, kLiveLinkFaceValues> map;
  int blendshapes = 0;
  for (int i = 0; i < kLiveLinkFaceValues; ++i) {
    map[i] = -1;
    for (size_t j = 0; j < names.size(); ++j) {
      if (names[j] == LiveLinkFaceOrder()[i]) {
        map[i] = static_cast<int>(j);
        blendshapes += i < 52;
        break;
      }
    }
  }
  if (blendshapes == 0) {
    return absl::InvalidArgumentError(
        "the model's features have none of the ARKit blendshape names Live Link Face sends (is it "
        "a face model?)");
  }
  return map;
}

namespace {

// getaddrinfo of "host:port" / "[v6]:port" (passive: a bind address).
absl::StatusOr<addrinfo*> Resolve(const std::string& host_port, bool passive) {
  std::string host, port;
  if (!host_port.empty() && host_port[0] == '[') {
    const size_t close = host_port.find("]:");
    if (close == std::string::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat("bad address '", host_port, "' (want [v6]:port)"));
    }
    host = host_port.substr(1, close - 1);
    port = host_port.substr(close + 2);
  } else {
    const size_t colon = host_port.rfind(':');
    if (colon == std::string::npos || colon == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("bad address '", host_port, "' (want host:port)"));
    }
    host = host_port.substr(0, colon);
    port = host_port.substr(colon + 1);
  }
  int p;
  if (!absl::SimpleAtoi(port, &p) || p < (passive ? 0 : 1) || p > 65535) {
    return absl::InvalidArgumentError(absl::StrCat("bad port in '", host_port, "'"));
  }
  addrinfo hints{};
  hints.ai_socktype = SOCK_DGRAM;
  if (passive) hints.ai_flags = AI_PASSIVE;
  addrinfo* res = nullptr;
  if (int rc = ::getaddrinfo(host.c_str(), port.c_str(), &hints, &res); rc != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("cannot resolve '", host, "': ", ::gai_strerror(rc)));
  }
  return res;
}

}  // namespace

absl::StatusOr<UdpSender> UdpSender::Open(const std::string& host_port) {
  absl::StatusOr<addrinfo*> res = Resolve(host_port, false);
  if (!res.ok()) return res.status();
  UdpSender s;
  s.fd_ = ::socket((*res)->ai_family, SOCK_DGRAM, 0);
  if (s.fd_ < 0) {
    const int e = errno;
    ::freeaddrinfo(*res);
    return absl::UnavailableError(absl::StrCat("socket: ", std::strerror(e)));
  }
  const auto* a = reinterpret_cast<const unsigned char*>((*res)->ai_addr);
  s.addr_.assign(a, a + (*res)->ai_addrlen);
  ::freeaddrinfo(*res);
  return s;
}

absl::StatusOr<UdpReceiver> UdpReceiver::Open(const std::string& host_port) {
  absl::StatusOr<addrinfo*> res = Resolve(host_port, true);
  if (!res.ok()) return res.status();
  UdpReceiver r;
  r.fd_ = ::socket((*res)->ai_family, SOCK_DGRAM, 0);
  int e = errno;
  if (r.fd_ >= 0 && ::bind(r.fd_, (*res)->ai_addr, (*res)->ai_addrlen) != 0) {
    e = errno;
    ::close(r.fd_);
    r.fd_ = -1;
  }
  ::freeaddrinfo(*res);
  if (r.fd_ < 0) {
    return absl::UnavailableError(
        absl::StrCat("cannot listen on ", host_port, ": ", std::strerror(e)));
  }
  sockaddr_storage bound{};
  socklen_t len = sizeof bound;
  if (::getsockname(r.fd_, reinterpret_cast<sockaddr*>(&bound), &len) == 0) {
    r.port_ =
        ntohs(bound.ss_family == AF_INET6 ? reinterpret_cast<const sockaddr_in6*>(&bound)->sin6_port
                                          : reinterpret_cast<const sockaddr_in*>(&bound)->sin_port);
  }
  return r;
}

UdpReceiver::UdpReceiver(UdpReceiver&& o) noexcept : fd_(o.fd_), port_(o.port_) { o.fd_ = -1; }

UdpReceiver::~UdpReceiver() {
  if (fd_ >= 0) ::close(fd_);
}

bool UdpReceiver::Receive(int timeout_ms, std::string* datagram) {
  pollfd p{fd_, POLLIN, 0};
  if (::poll(&p, 1, timeout_ms) <= 0) return false;
  datagram->resize(65536);
  const ssize_t n = ::recv(fd_, datagram->data(), datagram->size(), 0);
  if (n < 0) return false;
  datagram->resize(static_cast<size_t>(n));
  return true;
}

UdpSender::UdpSender(UdpSender&& o) noexcept : fd_(o.fd_), addr_(std::move(o.addr_)) { o.fd_ = -1; }

UdpSender& UdpSender::operator=(UdpSender&& o) noexcept {
  if (this != &o) {
    if (fd_ >= 0) ::close(fd_);
    fd_ = o.fd_;
    addr_ = std::move(o.addr_);
    o.fd_ = -1;
  }
  return *this;
}

UdpSender::~UdpSender() {
  if (fd_ >= 0) ::close(fd_);
}

absl::Status UdpSender::Send(absl::Span<const char> bytes) {
  const ssize_t n =
      ::sendto(fd_, bytes.data(), bytes.size(), 0, reinterpret_cast<const sockaddr*>(addr_.data()),
               static_cast<socklen_t>(addr_.size()));
  if (n < 0) return absl::UnavailableError(absl::StrCat("sendto: ", std::strerror(errno)));
  if (static_cast<size_t>(n) != bytes.size()) {
    return absl::UnavailableError(absl::StrCat("sendto sent ", n, " of ", bytes.size(), " bytes"));
  }
  return absl::OkStatus();
}

}  // namespace undriven
