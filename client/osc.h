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

}  // namespace undriven

#endif  // UNDRIVEN_CLIENT_OSC_H_
