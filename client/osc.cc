#include "client/osc.h"

#include <cmath>
#include <cstring>

namespace undriven {
namespace {

void PutU32(uint32_t v, std::string* out) {
  for (int shift = 24; shift >= 0; shift -= 8)
    out->push_back(static_cast<char>((v >> shift) & 0xff));
}

void PutString(const std::string& s, std::string* out) {
  *out += s;
  const size_t pad = 4 - s.size() % 4;  // 1..4 NULs: at least one terminator
  out->append(pad, '\0');
}

}  // namespace

OscMessage& OscMessage::Int(int32_t v) {
  tags_ += 'i';
  PutU32(static_cast<uint32_t>(v), &args_);
  return *this;
}

OscMessage& OscMessage::Float(float v) {
  tags_ += 'f';
  uint32_t bits;
  std::memcpy(&bits, &v, sizeof bits);
  PutU32(bits, &args_);
  return *this;
}

OscMessage& OscMessage::String(const std::string& v) {
  tags_ += 's';
  PutString(v, &args_);
  return *this;
}

std::string OscMessage::Encode() const {
  std::string out;
  out.reserve(address_.size() + tags_.size() + args_.size() + 8);
  PutString(address_, &out);
  PutString(tags_, &out);
  out += args_;
  return out;
}

uint64_t OscTimeTag(double unix_seconds) {
  constexpr double kUnixToNtp = 2208988800.0;  // seconds from 1900 to 1970
  const double t = unix_seconds + kUnixToNtp;
  const double whole = std::floor(t);
  const uint64_t frac = static_cast<uint64_t>((t - whole) * 4294967296.0);
  return static_cast<uint64_t>(whole) << 32 | (frac & 0xffffffffu);
}

std::string EncodeOscBundle(const std::vector<std::string>& messages, uint64_t time_tag) {
  std::string out = std::string("#bundle") + '\0';
  PutU32(static_cast<uint32_t>(time_tag >> 32), &out);
  PutU32(static_cast<uint32_t>(time_tag & 0xffffffffu), &out);
  for (const std::string& m : messages) {
    PutU32(static_cast<uint32_t>(m.size()), &out);
    out += m;
  }
  return out;
}

}  // namespace undriven
