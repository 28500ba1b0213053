#include "engine/checkpoint/checkpoint.h"

#include <cstring>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "engine/util/bytes.h"
#include "engine/util/crc32.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

constexpr uint32_t kMaxEntries = 1u << 20;
constexpr uint32_t kMaxDim = 1u << 24;

}  // namespace

absl::StatusOr<std::string> Checkpoint::GetString(const std::string& key) const {
  auto it = config.find(key);
  if (it == config.end())
    return absl::InvalidArgumentError(absl::StrCat("checkpoint config has no '", key, "'"));
  return it->second;
}

absl::StatusOr<int64_t> Checkpoint::GetInt(const std::string& key) const {
  absl::StatusOr<std::string> s = GetString(key);
  if (!s.ok()) return s.status();
  int64_t v;
  if (!absl::SimpleAtoi(*s, &v)) {
    return absl::InvalidArgumentError(
        absl::StrCat("checkpoint config '", key, "' = '", *s, "' is not an integer"));
  }
  return v;
}

absl::StatusOr<double> Checkpoint::GetDouble(const std::string& key) const {
  absl::StatusOr<std::string> s = GetString(key);
  if (!s.ok()) return s.status();
  double v;
  if (!absl::SimpleAtod(*s, &v)) {
    return absl::InvalidArgumentError(
        absl::StrCat("checkpoint config '", key, "' = '", *s, "' is not a number"));
  }
  return v;
}

absl::StatusOr<const Eigen::MatrixXf*> Checkpoint::GetTensor(const std::string& name) const {
  auto it = tensors.find(name);
  if (it == tensors.end())
    return absl::InvalidArgumentError(absl::StrCat("checkpoint has no tensor '", name, "'"));
  return &it->second;
}

std::string EncodeCheckpoint(const Checkpoint& ckpt) {
  ByteWriter p;
  p.Str(ckpt.model_type);
  p.U32(static_cast<uint32_t>(ckpt.config.size()));
  for (const auto& [k, v] : ckpt.config) {
    p.Str(k);
    p.Str(v);
  }
  p.U8(static_cast<uint8_t>(ckpt.spec.kind));
  p.F64(ckpt.spec.fps);
  p.U32(static_cast<uint32_t>(ckpt.spec.names.size()));
  for (const std::string& n : ckpt.spec.names) p.Str(n);
  p.Str(ckpt.spec.bvh_hierarchy);
  p.Str(ckpt.spec.motion_root);
  p.F32Array(ckpt.norm.mean.data(), ckpt.norm.mean.size());
  p.F32Array(ckpt.norm.std.data(), ckpt.norm.std.size());
  p.U32(static_cast<uint32_t>(ckpt.norm.constant.size()));
  for (bool c : ckpt.norm.constant) p.U8(c ? 1 : 0);
  p.U32(static_cast<uint32_t>(ckpt.tensors.size()));
  for (const auto& [name, t] : ckpt.tensors) {
    p.Str(name);
    p.U32(static_cast<uint32_t>(t.rows()));
    p.U32(static_cast<uint32_t>(t.cols()));
    p.F32Array(t.data(), t.size());
  }
  const std::string& payload = p.bytes();
  ByteWriter out;
  out.Raw(absl::string_view(kCheckpointMagic, sizeof(kCheckpointMagic)));
  out.U32(kCheckpointFormatVersion);
  out.U64(payload.size());
  out.U32(Crc32(payload));
  out.Raw(payload);
  return out.Release();
}

absl::StatusOr<Checkpoint> DecodeCheckpoint(absl::string_view bytes, absl::string_view source) {
  auto data_loss = [&](absl::string_view what) {
    return absl::DataLossError(absl::StrCat(source, ": ", what));
  };
  auto invalid = [&](absl::string_view what) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": ", what));
  };
  if (bytes.size() < kCheckpointHeaderSize) {
    return data_loss(absl::StrCat("truncated: ", bytes.size(), " bytes, shorter than the ",
                                  kCheckpointHeaderSize, "-byte header"));
  }
  if (std::memcmp(bytes.data(), kCheckpointMagic, sizeof(kCheckpointMagic)) != 0) {
    return invalid("not an Undriven checkpoint (bad magic)");
  }
  ByteReader h(bytes.substr(8, kCheckpointHeaderSize - 8));
  uint32_t version = 0, crc = 0;
  uint64_t size = 0;
  h.U32(&version);
  h.U64(&size);
  h.U32(&crc);
  if (version != kCheckpointFormatVersion) {
    return invalid(absl::StrCat("format version ", version, " is not supported (this build reads ",
                                kCheckpointFormatVersion, ")"));
  }
  const uint64_t have = bytes.size() - kCheckpointHeaderSize;
  if (have < size) {
    return data_loss(
        absl::StrCat("truncated: header declares a ", size, "-byte payload, file has ", have));
  }
  if (have > size) {
    return data_loss(absl::StrCat(have - size, " unexpected bytes after the payload"));
  }
  absl::string_view payload = bytes.substr(kCheckpointHeaderSize);
  if (uint32_t actual = Crc32(payload); actual != crc) {
    return data_loss(absl::StrCat("checksum mismatch (stored ", crc, ", computed ", actual,
                                  "): the file is corrupt"));
  }
  // The CRC matched, so a parse failure below means a writer bug or a crafted
  // file: still reported, never half-loaded.
  ByteReader r(payload);
  Checkpoint c;
  auto malformed = [&](absl::string_view part) {
    return data_loss(absl::StrCat("malformed payload at byte ", r.position(), " (", part, ")"));
  };
  uint32_t n = 0;
  if (!r.Str(&c.model_type)) return malformed("model type");
  if (!r.U32(&n) || n > kMaxEntries) return malformed("config count");
  for (uint32_t i = 0; i < n; ++i) {
    std::string k, v;
    if (!r.Str(&k) || !r.Str(&v)) return malformed("config entry");
    c.config[k] = v;
  }
  uint8_t kind = 0;
  if (!r.U8(&kind) || !r.F64(&c.spec.fps)) return malformed("feature spec");
  if (kind != static_cast<uint8_t>(MotionKind::kBody) &&
      kind != static_cast<uint8_t>(MotionKind::kFace)) {
    return invalid(absl::StrCat("unknown motion kind ", static_cast<int>(kind)));
  }
  c.spec.kind = static_cast<MotionKind>(kind);
  if (!(c.spec.fps > 0 && c.spec.fps <= 1000))
    return invalid(absl::StrCat("bad frame rate ", c.spec.fps));
  if (!r.U32(&n) || n > kMaxDim) return malformed("feature name count");
  c.spec.names.resize(n);
  for (uint32_t i = 0; i < n; ++i) {
    if (!r.Str(&c.spec.names[i])) return malformed("feature name");
  }
  if (!r.Str(&c.spec.bvh_hierarchy) || !r.Str(&c.spec.motion_root)) return malformed("rig");
  std::vector<float> mean, stdv;
  if (!r.F32Array(&mean) || !r.F32Array(&stdv)) return malformed("normalisation");
  if (!r.U32(&n) || n > kMaxDim) return malformed("constant flags");
  c.norm.constant.resize(n);
  for (uint32_t i = 0; i < n; ++i) {
    uint8_t b;
    if (!r.U8(&b)) return malformed("constant flags");
    c.norm.constant[i] = b != 0;
  }
  const size_t d = c.spec.names.size();
  if (mean.size() != d || stdv.size() != d || c.norm.constant.size() != d) {
    return invalid(absl::StrCat("normalisation has ", mean.size(), "/", stdv.size(), "/",
                                c.norm.constant.size(), " channels for ", d, " features"));
  }
  c.norm.mean = Eigen::Map<Eigen::VectorXf>(mean.data(), d);
  c.norm.std = Eigen::Map<Eigen::VectorXf>(stdv.data(), d);
  for (size_t i = 0; i < d; ++i) {
    if (!(c.norm.std[i] > 0) || !std::isfinite(c.norm.mean[i])) {
      return invalid(absl::StrCat("normalisation of feature ", c.spec.names[i], " is not valid"));
    }
  }
  if (!r.U32(&n) || n > kMaxEntries) return malformed("tensor count");
  for (uint32_t i = 0; i < n; ++i) {
    std::string name;
    uint32_t rows, cols;
    uint64_t count;
    if (!r.Str(&name) || !r.U32(&rows) || !r.U32(&cols) || !r.U64(&count))
      return malformed("tensor");
    if (static_cast<uint64_t>(rows) * cols != count) {
      return invalid(absl::StrCat("tensor ", name, " declares ", rows, "x", cols, " but holds ",
                                  count, " values"));
    }
    if (count > r.remaining() / sizeof(float))
      return malformed("tensor");  // before sizing a matrix by it
    if (c.tensors.count(name) != 0) return invalid(absl::StrCat("tensor ", name, " appears twice"));
    Eigen::MatrixXf& t = c.tensors[name];
    t.resize(rows, cols);
    if (!r.F32Values(count, t.data())) return malformed("tensor");
  }
  if (r.remaining() != 0) return malformed("trailing bytes");
  return c;
}

absl::Status WriteCheckpointFile(const std::string& path, const Checkpoint& ckpt) {
  return WriteFileAtomic(path, EncodeCheckpoint(ckpt));
}

absl::StatusOr<Checkpoint> ReadCheckpointFile(const std::string& path) {
  absl::StatusOr<std::string> bytes = ReadFile(path);
  if (!bytes.ok()) return bytes.status();
  return DecodeCheckpoint(*bytes, path);
}

}  // namespace undriven
