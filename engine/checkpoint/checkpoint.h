// The checkpoint file: everything needed to serve a model, in one file.
//
// Layout (all integers little-endian):
//
//   offset  size  field
//   0       8     magic "UNDRVCKP"
//   8       4     format version (kFormatVersion)
//   12      8     payload size in bytes
//   20      4     CRC-32 of the payload
//   24      ...   payload:
//                   str   model type ("vqvae", later stages add theirs)
//                   u32   n; n x (str key, str value)         model config
//                   u8    motion kind; f64 fps
//                   u32   n; n x str                          feature names
//                   str   BVH hierarchy; str motion root      (body rigs)
//                   f32[] norm mean; f32[] norm std; u8[]-as-u32 count + bytes constant flags
//                   u32   n; n x (str name, u32 rows, u32 cols, f32[] values)  tensors
//
// (str = u32 length + bytes; f32[] = u64 count + values.)
//
// Decoding checks the magic, the version, the size (a truncated file is
// DataLoss), the CRC (a corrupted file is DataLoss), then parses the payload
// strictly and checks that its parts agree (InvalidArgument). It returns the
// whole checkpoint or an error, never a part of one.
#ifndef UNDRIVEN_ENGINE_CHECKPOINT_CHECKPOINT_H_
#define UNDRIVEN_ENGINE_CHECKPOINT_CHECKPOINT_H_

#include <cstdint>
#include <map>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "engine/data/dataset.h"
#include "engine/data/motion.h"
#include "engine/nn/mlp.h"

namespace undriven {

inline constexpr char kCheckpointMagic[8] = {'U', 'N', 'D', 'R', 'V', 'C', 'K', 'P'};
inline constexpr uint32_t kCheckpointFormatVersion = 1;
inline constexpr size_t kCheckpointHeaderSize = 24;

struct Checkpoint {
  std::string model_type;
  std::map<std::string, std::string> config;
  FeatureSpec spec;
  NormStats norm;
  TensorMap tensors;

  // Config lookups with a clear error naming the key.
  absl::StatusOr<std::string> GetString(const std::string& key) const;
  absl::StatusOr<int64_t> GetInt(const std::string& key) const;
  absl::StatusOr<double> GetDouble(const std::string& key) const;
  absl::StatusOr<const Eigen::MatrixXf*> GetTensor(const std::string& name) const;
};

std::string EncodeCheckpoint(const Checkpoint& ckpt);
// `source` names the bytes in errors (usually the path).
absl::StatusOr<Checkpoint> DecodeCheckpoint(absl::string_view bytes, absl::string_view source);

absl::Status WriteCheckpointFile(const std::string& path, const Checkpoint& ckpt);
absl::StatusOr<Checkpoint> ReadCheckpointFile(const std::string& path);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_CHECKPOINT_CHECKPOINT_H_
