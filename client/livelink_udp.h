// Unreal's Live Link Face, live: frames as the iPhone Live Link Face app
// sends them, one UDP datagram per frame, so Unreal's Live Link window (the
// "Live Link Face" source, port 11111 by default) shows the subject.
//
// Datagram, packet version 6, every number big-endian:
//   u8   version (6)
//   i32  byte length, then the device id (UTF-8, no terminator)
//   i32  byte length, then the subject name (UTF-8, no terminator)
//   i32  frame number, f32 subframe, i32 fps numerator, i32 fps denominator
//   u8   value count (61)
//   61 x f32 in the app's order (LiveLinkFaceOrder): 52 ARKit blendshapes,
//        HeadYaw, HeadPitch, HeadRoll, LeftEyeYaw/Pitch/Roll, RightEyeYaw/Pitch/Roll
#ifndef UNDRIVEN_CLIENT_LIVELINK_UDP_H_
#define UNDRIVEN_CLIENT_LIVELINK_UDP_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"

namespace undriven {

inline constexpr int kLiveLinkFaceValues = 61;
inline constexpr uint8_t kLiveLinkFacePacketVersion = 6;

// The 61 channel names in the order the app sends (and writes in its CSV).
const std::array<const char*, kLiveLinkFaceValues>& LiveLinkFaceOrder();

struct LiveLinkFaceFrame {
  std::string device_id;
  std::string subject;
  int32_t frame = 0;
  float subframe = 0;
  int32_t fps_numerator = 30;
  int32_t fps_denominator = 1;
  std::array<float, kLiveLinkFaceValues> values{};
};

// A device id shaped as the app's: its device's 36-character UUID,
// "8-4-4-4-12" upper-case hex (receivers such as PyLiveLinkFace read exactly
// 36 bytes there). Stable: the same for the same machine (hostname) and
// subject, different for another subject, so that two bridges on one
// machine are two devices. RFC 4122 version 5 / variant bits set; the hash
// is FNV-1a, not SHA-1 (nothing relies on it being a real name-based UUID).
std::string DefaultLiveLinkDeviceId(const std::string& subject);
// Whether `id` has that shape.
bool IsUuidShaped(const std::string& id);

// The datagram's bytes. InvalidArgument for a device id or subject longer
// than 256 bytes (Unreal's receiver limit) or empty.
absl::StatusOr<std::string> EncodeLiveLinkFacePacket(const LiveLinkFaceFrame& frame);

// For each of the 61 app channels, the index of the same name among a
// model's `feature_names`, or -1 (sent as 0). InvalidArgument when no
// blendshape matches (not a face model).
absl::StatusOr<std::array<int, kLiveLinkFaceValues>> LiveLinkFaceMapping(
    const std::vector<std::string>& feature_names);

// A UDP socket sending datagrams to one host:port (IPv4 or IPv6; names are
// resolved once). Move-only; closes its socket.
class UdpSender {
 public:
  // "host:port" or "[v6]:port". InvalidArgument naming the address when it
  // does not parse or resolve.
  static absl::StatusOr<UdpSender> Open(const std::string& host_port);
  UdpSender(UdpSender&& o) noexcept;
  UdpSender& operator=(UdpSender&& o) noexcept;
  UdpSender(const UdpSender&) = delete;
  UdpSender& operator=(const UdpSender&) = delete;
  ~UdpSender();

  // One datagram. Unavailable with the OS's reason when it could not be sent.
  absl::Status Send(absl::Span<const char> bytes);

 private:
  UdpSender() = default;
  int fd_ = -1;
  std::vector<unsigned char> addr_;  // the sockaddr
};

// A UDP socket bound to "host:port" (port 0: any free one), for bridges that
// receive (`undriven vmc --listen`).
class UdpReceiver {
 public:
  // Unavailable naming the address and the OS's reason when it cannot bind.
  static absl::StatusOr<UdpReceiver> Open(const std::string& host_port);
  UdpReceiver(UdpReceiver&& o) noexcept;
  UdpReceiver& operator=(UdpReceiver&&) = delete;
  UdpReceiver(const UdpReceiver&) = delete;
  UdpReceiver& operator=(const UdpReceiver&) = delete;
  ~UdpReceiver();

  int port() const { return port_; }
  // The next datagram, waiting at most `timeout_ms`; false if none came.
  bool Receive(int timeout_ms, std::string* datagram);

 private:
  UdpReceiver() = default;
  int fd_ = -1;
  int port_ = 0;
};

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_LIVELINK_UDP_H_
