#include "engine/util/bytes.h"

#include <cstring>

namespace undriven {
namespace {

constexpr bool kHostIsLittleEndian = __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__;

template <typename T>
void PutLE(std::string* out, T v) {
  static_assert(sizeof(T) <= 8, "fixed-width only");
  uint64_t bits = 0;
  std::memcpy(&bits, &v, sizeof(T));
  for (size_t i = 0; i < sizeof(T); ++i)
    out->push_back(static_cast<char>((bits >> (8 * i)) & 0xff));
}

template <typename T>
T GetLE(const char* p) {
  uint64_t bits = 0;
  for (size_t i = 0; i < sizeof(T); ++i) {
    bits |= static_cast<uint64_t>(static_cast<unsigned char>(p[i])) << (8 * i);
  }
  T v;
  std::memcpy(&v, &bits, sizeof(T));
  return v;
}

}  // namespace

void ByteWriter::U32(uint32_t v) { PutLE(&out_, v); }
void ByteWriter::U64(uint64_t v) { PutLE(&out_, v); }
void ByteWriter::F32(float v) { PutLE(&out_, v); }
void ByteWriter::F64(double v) { PutLE(&out_, v); }
void ByteWriter::Str(absl::string_view s) {
  U32(static_cast<uint32_t>(s.size()));
  out_.append(s.data(), s.size());
}
void ByteWriter::F32Array(const float* data, uint64_t n) {
  U64(n);
  if (n == 0) return;  // `data` may be null
  if (kHostIsLittleEndian) {
    out_.append(reinterpret_cast<const char*>(data), n * sizeof(float));
  } else {
    for (uint64_t i = 0; i < n; ++i) F32(data[i]);
  }
}

bool ByteReader::Take(size_t n, const char** p) {
  if (!ok_ || n > remaining()) {
    ok_ = false;
    return false;
  }
  *p = data_.data() + pos_;
  pos_ += n;
  return true;
}

bool ByteReader::U8(uint8_t* v) {
  const char* p;
  if (!Take(1, &p)) return false;
  *v = static_cast<uint8_t>(*p);
  return true;
}
bool ByteReader::U32(uint32_t* v) {
  const char* p;
  if (!Take(4, &p)) return false;
  *v = GetLE<uint32_t>(p);
  return true;
}
bool ByteReader::U64(uint64_t* v) {
  const char* p;
  if (!Take(8, &p)) return false;
  *v = GetLE<uint64_t>(p);
  return true;
}
bool ByteReader::F32(float* v) {
  const char* p;
  if (!Take(4, &p)) return false;
  *v = GetLE<float>(p);
  return true;
}
bool ByteReader::F64(double* v) {
  const char* p;
  if (!Take(8, &p)) return false;
  *v = GetLE<double>(p);
  return true;
}
bool ByteReader::Str(std::string* s, uint32_t max_len) {
  uint32_t n;
  if (!U32(&n)) return false;
  if (n > max_len) {
    ok_ = false;
    return false;
  }
  const char* p;
  if (!Take(n, &p)) return false;
  s->assign(p, n);
  return true;
}
bool ByteReader::F32Array(std::vector<float>* v) {
  uint64_t n;
  if (!U64(&n)) return false;
  if (n > remaining() / 4) {
    ok_ = false;
    return false;
  }
  v->resize(n);
  return F32Values(n, v->data());
}
bool ByteReader::F32Values(uint64_t n, float* out) {
  const char* p;
  if (n > remaining() / 4 || !Take(n * 4, &p)) {
    ok_ = false;
    return false;
  }
  if (n == 0) return true;  // `out` may be null (an empty vector's data())
  if (kHostIsLittleEndian) {
    std::memcpy(out, p, n * sizeof(float));  // the format's byte order: a plain copy
  } else {
    for (uint64_t i = 0; i < n; ++i) out[i] = GetLE<float>(p + 4 * i);
  }
  return true;
}
bool ByteReader::Raw(size_t n, absl::string_view* out) {
  const char* p;
  if (!Take(n, &p)) return false;
  *out = absl::string_view(p, n);
  return true;
}

}  // namespace undriven
