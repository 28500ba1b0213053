// Open Sound Control 1.0 encoding (what the VMC protocol rides on): messages
// with int32 / float32 / string arguments, and bundles with a time tag.
//
//   message: address (OSC-string), type tags (",sf..." OSC-string), arguments
//   OSC-string: the bytes, then 1-4 NULs so the length is a multiple of 4
//   int32, float32: 4 bytes big-endian (IEEE 754 for floats)
//   bundle: "#bundle\0", 8-byte NTP time tag (1 = immediately), then per
//           element an int32 size and the element's bytes
#ifndef UNDRIVEN_CLIENT_OSC_H_
#define UNDRIVEN_CLIENT_OSC_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace undriven {

class OscMessage {
 public:
  explicit OscMessage(std::string address) : address_(std::move(address)) {}
  OscMessage& Int(int32_t v);
  OscMessage& Float(float v);
  OscMessage& String(const std::string& v);
  const std::string& address() const { return address_; }
  // The encoded message.
  std::string Encode() const;

 private:
  std::string address_;
  std::string tags_ = ",";
  std::string args_;
};

// The time tag meaning "immediately".
inline constexpr uint64_t kOscImmediately = 1;
// NTP time (seconds since 1900 in the high 32 bits, fraction in the low 32)
// of a Unix time in seconds.
uint64_t OscTimeTag(double unix_seconds);

// A bundle of encoded messages.
std::string EncodeOscBundle(const std::vector<std::string>& messages, uint64_t time_tag);

// A received message: its address and arguments. Types other than i, f and
// s that carry data (h, t, d, b, ...) are refused; T/F/N/I (no data) are
// skipped.
struct OscArgument {
  char type = 0;  // 'i', 'f' or 's'
  int32_t i = 0;
  float f = 0;
  std::string s;
};
struct OscReceived {
  std::string address;
  std::vector<OscArgument> args;
};

// Every message of one datagram (a message, or a bundle of messages and
// bundles, nested at most 8 deep), in order. InvalidArgument naming the
// offset and the problem for anything that does not follow OSC 1.0.
absl::StatusOr<std::vector<OscReceived>> DecodeOscPacket(absl::string_view packet);

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_OSC_H_
