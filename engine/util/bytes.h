// Little-endian byte encoding for on-disk formats.
//
// ByteWriter appends fixed-width integers, floats and length-prefixed strings
// to a std::string. ByteReader reads them back from a borrowed byte view and
// never reads past the end: every accessor returns false (and records the
// failure) instead, so parsers built on it take untrusted bytes safely.
//
// Neither class is thread-safe; use one per thread.
#ifndef UNDRIVEN_ENGINE_UTIL_BYTES_H_
#define UNDRIVEN_ENGINE_UTIL_BYTES_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/strings/string_view.h"

namespace undriven {

class ByteWriter {
 public:
  void U8(uint8_t v) { out_.push_back(static_cast<char>(v)); }
  void U32(uint32_t v);
  void U64(uint64_t v);
  void F32(float v);
  void F64(double v);
  // u32 length followed by the bytes.
  void Str(absl::string_view s);
  // u64 count followed by the values.
  void F32Array(const float* data, uint64_t n);
  void Raw(absl::string_view s) { out_.append(s.data(), s.size()); }

  const std::string& bytes() const { return out_; }
  std::string Release() { return std::move(out_); }

 private:
  std::string out_;
};

class ByteReader {
 public:
  // `data` must outlive the reader.
  explicit ByteReader(absl::string_view data) : data_(data) {}

  bool U8(uint8_t* v);
  bool U32(uint32_t* v);
  bool U64(uint64_t* v);
  bool F32(float* v);
  bool F64(double* v);
  // Fails when the declared length is longer than `max_len` or than the bytes left.
  bool Str(std::string* s, uint32_t max_len = 1u << 24);
  // Fails when the declared count does not fit in the bytes left.
  bool F32Array(std::vector<float>* v);
  // Reads `n` raw little-endian floats (no count) into `out`.
  bool F32Values(uint64_t n, float* out);
  bool Raw(size_t n, absl::string_view* out);

  size_t remaining() const { return data_.size() - pos_; }
  size_t position() const { return pos_; }
  bool ok() const { return ok_; }

 private:
  bool Take(size_t n, const char** p);

  absl::string_view data_;
  size_t pos_ = 0;
  bool ok_ = true;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_UTIL_BYTES_H_
