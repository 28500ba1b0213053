#include "client/osc.h"

#include <cmath>
#include <cstring>

#include "absl/strings/str_cat.h"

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

namespace {

class OscReader {
 public:
  OscReader(absl::string_view data, size_t base) : data_(data), base_(base) {}
  bool done() const { return pos_ == data_.size(); }
  size_t offset() const { return base_ + pos_; }

  absl::Status Error(absl::string_view what) const {
    return absl::InvalidArgumentError(absl::StrCat("OSC packet, byte ", offset(), ": ", what));
  }
  absl::StatusOr<uint32_t> U32() {
    if (data_.size() - pos_ < 4) return Error("truncated (a 4-byte value needed)");
    uint32_t v = 0;
    for (int k = 0; k < 4; ++k) v = v << 8 | static_cast<unsigned char>(data_[pos_ + k]);
    pos_ += 4;
    return v;
  }
  // An OSC-string: bytes up to a NUL, padded with NULs to a multiple of 4.
  absl::StatusOr<std::string> String() {
    const size_t end = data_.find('\0', pos_);
    if (end == absl::string_view::npos) return Error("string without a NUL terminator");
    std::string s(data_.substr(pos_, end - pos_));
    const size_t next = (end / 4 + 1) * 4;
    if (next > data_.size()) return Error("string padding runs past the end");
    for (size_t k = end; k < next; ++k) {
      if (data_[k] != '\0') return Error("string padding is not NUL bytes");
    }
    pos_ = next;
    return s;
  }
  absl::string_view Take(size_t n) {
    absl::string_view v = data_.substr(pos_, n);
    pos_ += n;
    return v;
  }
  size_t left() const { return data_.size() - pos_; }

 private:
  absl::string_view data_;
  size_t base_;
  size_t pos_ = 0;
};

absl::Status DecodeElement(absl::string_view data, size_t base, int depth,
                           std::vector<OscReceived>* out) {
  OscReader r(data, base);
  if (data.empty()) return r.Error("empty element");
  if (data[0] == '#') {
    absl::StatusOr<std::string> tag = r.String();
    if (!tag.ok()) return tag.status();
    if (*tag != "#bundle") return r.Error(absl::StrCat("'", *tag, "' is not #bundle"));
    if (depth >= 8) return r.Error("bundles nested more than 8 deep");
    for (int k = 0; k < 2; ++k) {  // the time tag: every element is applied on arrival
      if (absl::StatusOr<uint32_t> t = r.U32(); !t.ok()) return t.status();
    }
    while (!r.done()) {
      absl::StatusOr<uint32_t> size = r.U32();
      if (!size.ok()) return size.status();
      if (*size % 4 != 0 || *size > r.left()) {
        return r.Error(absl::StrCat("bundle element of ", *size, " bytes (", r.left(),
                                    " left; a multiple of 4 needed)"));
      }
      const size_t at = r.offset();
      if (absl::Status s = DecodeElement(r.Take(*size), at, depth + 1, out); !s.ok()) return s;
    }
    return absl::OkStatus();
  }
  if (data[0] != '/') return r.Error("a message address must start with '/'");
  OscReceived m;
  absl::StatusOr<std::string> address = r.String();
  if (!address.ok()) return address.status();
  m.address = *std::move(address);
  if (r.done()) {  // OSC 1.0 allows a message without a type tag string
    out->push_back(std::move(m));
    return absl::OkStatus();
  }
  absl::StatusOr<std::string> tags = r.String();
  if (!tags.ok()) return tags.status();
  if (tags->empty() || (*tags)[0] != ',') return r.Error("type tags must start with ','");
  for (size_t k = 1; k < tags->size(); ++k) {
    const char t = (*tags)[k];
    OscArgument a;
    a.type = t;
    if (t == 'i' || t == 'f') {
      absl::StatusOr<uint32_t> v = r.U32();
      if (!v.ok()) return v.status();
      if (t == 'i') {
        a.i = static_cast<int32_t>(*v);
      } else {
        const uint32_t bits = *v;
        std::memcpy(&a.f, &bits, sizeof bits);
      }
    } else if (t == 's') {
      absl::StatusOr<std::string> v = r.String();
      if (!v.ok()) return v.status();
      a.s = *std::move(v);
    } else if (t == 'T' || t == 'F' || t == 'N' || t == 'I') {
      continue;
    } else {
      return r.Error(absl::StrCat("argument type '", std::string(1, t), "' of ", m.address,
                                  " is not supported (i, f, s)"));
    }
    m.args.push_back(std::move(a));
  }
  if (!r.done())
    return r.Error(absl::StrCat(r.left(), " bytes after the arguments of ", m.address));
  out->push_back(std::move(m));
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::vector<OscReceived>> DecodeOscPacket(absl::string_view packet) {
  std::vector<OscReceived> out;
  if (absl::Status s = DecodeElement(packet, 0, 0, &out); !s.ok()) return s;
  return out;
}

}  // namespace undriven
