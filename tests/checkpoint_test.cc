#include "engine/checkpoint/checkpoint.h"

#include <filesystem>

#include "engine/checkpoint/model_dir.h"
#include "engine/util/crc32.h"
#include "engine/util/file.h"
#include "engine/vqvae/vqvae.h"
#include "gtest/gtest.h"
#include "test_util.h"

namespace undriven {
namespace {

VqVaeConfig TinyVqVae() {
  VqVaeConfig vc;
  vc.dim = 3;
  vc.latent = 4;
  vc.codebook_size = 8;
  vc.hidden = 16;
  return vc;
}

// A face checkpoint holding TinyVqVae() made from Rng(1).
Checkpoint MakeCheckpoint() {
  Checkpoint c;
  c.model_type = "vqvae";
  c.spec.kind = MotionKind::kFace;
  c.spec.fps = 30;
  c.spec.names = {"JawOpen", "EyeBlinkLeft", "HeadYaw"};
  c.norm.mean.resize(3);
  c.norm.mean << 0.1f, 0.2f, 0.0f;
  c.norm.std.resize(3);
  c.norm.std << 0.5f, 0.25f, 1.0f;
  c.norm.constant = {false, false, true};
  Rng rng(1);
  VqVae(TinyVqVae(), &rng).SaveTo(&c);
  c.config["note"] = "hello";
  return c;
}

TEST(Checkpoint, RoundTripsEverything) {
  Checkpoint c = MakeCheckpoint();
  absl::StatusOr<Checkpoint> d = DecodeCheckpoint(EncodeCheckpoint(c), "mem");
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(d->model_type, "vqvae");
  EXPECT_EQ(d->config, c.config);
  EXPECT_EQ(d->spec.names, c.spec.names);
  EXPECT_EQ(d->spec.fps, 30);
  EXPECT_EQ(d->norm.mean, c.norm.mean);
  EXPECT_EQ(d->norm.std, c.norm.std);
  EXPECT_EQ(d->norm.constant, c.norm.constant);
  ASSERT_EQ(d->tensors.size(), c.tensors.size());
  for (const auto& [name, t] : c.tensors) EXPECT_EQ(d->tensors.at(name), t) << name;
  absl::StatusOr<VqVae> m = VqVae::FromCheckpoint(*d);
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_EQ(m->codebook_size(), 8);
  // The loaded model is the saved one, its decoded token frames included.
  Rng rng(1);
  VqVae original(TinyVqVae(), &rng);
  EXPECT_EQ(m->codebook_values(), original.codebook_values());
  EXPECT_EQ(m->code_frames(), original.code_frames());
  const Eigen::MatrixXf x = Eigen::MatrixXf::Random(3, 5);
  EXPECT_EQ(m->Encode(x), original.Encode(x));
}

// Rewrites the header's CRC so a hand-edited payload reaches the parser.
void Reseal(std::string* bytes) {
  uint32_t crc = Crc32(absl::string_view(*bytes).substr(kCheckpointHeaderSize));
  for (int i = 0; i < 4; ++i) (*bytes)[20 + i] = static_cast<char>((crc >> (8 * i)) & 0xff);
}

TEST(Checkpoint, ATensorNamedTwiceIsInvalidArgument) {
  Checkpoint c = MakeCheckpoint();
  c.tensors["extra.one"] = Eigen::MatrixXf::Ones(2, 2);
  c.tensors["extra.two"] = Eigen::MatrixXf::Zero(2, 2);
  std::string bytes = EncodeCheckpoint(c);
  size_t at = bytes.find("extra.two");
  ASSERT_NE(at, std::string::npos);
  bytes.replace(at, 9, "extra.one");
  Reseal(&bytes);
  absl::Status s = DecodeCheckpoint(bytes, "dup").status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
  EXPECT_NE(s.message().find("tensor extra.one appears twice"), std::string::npos) << s;
}

TEST(Checkpoint, TensorCountBeyondThePayloadIsMalformed) {
  Checkpoint c;
  c.model_type = "t";
  c.tensors["only"] = Eigen::MatrixXf::Ones(4, 4);  // the last thing in the payload
  std::string bytes = EncodeCheckpoint(c);
  // rows x cols = count = 16 x 16 while 16 floats follow: the count lies.
  const size_t count_at = bytes.size() - 16 * 4 - 8;
  const size_t dims_at = count_at - 8;
  for (int i = 0; i < 4; ++i) {
    bytes[dims_at + i] = static_cast<char>(i == 0 ? 16 : 0);
    bytes[dims_at + 4 + i] = static_cast<char>(i == 0 ? 16 : 0);
    bytes[count_at + i] = static_cast<char>(i == 0 ? 0 : i == 1 ? 1 : 0);  // 256
  }
  Reseal(&bytes);
  absl::Status s = DecodeCheckpoint(bytes, "count").status();
  EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << s;
  EXPECT_NE(s.message().find("tensor"), std::string::npos) << s;
}

TEST(Checkpoint, EveryTruncationIsDataLoss) {
  const std::string bytes = EncodeCheckpoint(MakeCheckpoint());
  for (size_t n = 0; n < bytes.size(); n += std::max<size_t>(1, bytes.size() / 97)) {
    absl::StatusOr<Checkpoint> d = DecodeCheckpoint(bytes.substr(0, n), "cut.ckpt");
    ASSERT_FALSE(d.ok()) << n;
    if (n >= 8) {
      EXPECT_EQ(d.status().code(), absl::StatusCode::kDataLoss) << n << ": " << d.status();
      EXPECT_NE(d.status().message().find("truncated"), std::string::npos) << d.status();
    }
  }
}

TEST(Checkpoint, AnyFlippedPayloadByteIsDataLoss) {
  const std::string bytes = EncodeCheckpoint(MakeCheckpoint());
  for (size_t i = kCheckpointHeaderSize; i < bytes.size(); i += 13) {
    std::string bad = bytes;
    bad[i] ^= 0x20;
    absl::StatusOr<Checkpoint> d = DecodeCheckpoint(bad, "flip.ckpt");
    ASSERT_FALSE(d.ok()) << i;
    EXPECT_EQ(d.status().code(), absl::StatusCode::kDataLoss);
    EXPECT_NE(d.status().message().find("checksum mismatch"), std::string::npos);
    EXPECT_NE(d.status().message().find("flip.ckpt"), std::string::npos);
  }
}

TEST(Checkpoint, WrongMagicVersionOrTrailingBytes) {
  std::string bytes = EncodeCheckpoint(MakeCheckpoint());
  std::string magic = bytes;
  magic[0] = 'X';
  EXPECT_EQ(DecodeCheckpoint(magic, "m").status().code(), absl::StatusCode::kInvalidArgument);
  std::string version = bytes;
  version[8] = 9;
  absl::Status vs = DecodeCheckpoint(version, "v").status();
  EXPECT_EQ(vs.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(vs.message().find("format version 9"), std::string::npos) << vs;
  EXPECT_EQ(DecodeCheckpoint(bytes + "x", "t").status().code(), absl::StatusCode::kDataLoss);
}

TEST(Checkpoint, InconsistentContentsAreInvalidArgument) {
  Checkpoint c = MakeCheckpoint();
  c.norm.mean = Eigen::VectorXf::Zero(2);
  absl::Status s = DecodeCheckpoint(EncodeCheckpoint(c), "n").status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("normalisation"), std::string::npos) << s;
  // A model whose tensors do not fit its config.
  Checkpoint m = MakeCheckpoint();
  m.config["vqvae.hidden"] = "17";
  absl::StatusOr<Checkpoint> d = DecodeCheckpoint(EncodeCheckpoint(m), "h");
  ASSERT_TRUE(d.ok());
  absl::Status ms = VqVae::FromCheckpoint(*d).status();
  EXPECT_EQ(ms.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(ms.message().find("vqvae.enc.0.w"), std::string::npos) << ms;
  Checkpoint k = MakeCheckpoint();
  k.config.erase("vqvae.latent");
  EXPECT_NE(VqVae::FromCheckpoint(k).status().message().find("vqvae.latent"), std::string::npos);
}

TEST(ModelDir, PublishesNumberedVersionsAtomically) {
  testing_util::TempDir dir;
  Checkpoint c = MakeCheckpoint();
  EXPECT_TRUE(ListVersions(dir.path(), "face").empty());
  EXPECT_EQ(ReadLatestVersion(dir.path(), "face").status().code(), absl::StatusCode::kNotFound);
  absl::StatusOr<int64_t> v1 = PublishVersion(dir.path(), "face", 0, c);
  ASSERT_TRUE(v1.ok()) << v1.status();
  EXPECT_EQ(*v1, 1);
  c.config["note"] = "second";
  absl::StatusOr<int64_t> v2 = PublishVersion(dir.path(), "face", 0, c);
  ASSERT_TRUE(v2.ok());
  EXPECT_EQ(*v2, 2);
  EXPECT_EQ(PublishVersion(dir.path(), "face", 2, c).status().code(),
            absl::StatusCode::kAlreadyExists);
  // Leftovers a crashed writer or a person might leave are not versions.
  std::filesystem::create_directories(dir.File("face/.tmp-3-1"));
  testing_util::WriteText(dir.File("face/.tmp-3-1/model.ckpt"), "partial");
  std::filesystem::create_directories(dir.File("face/latest"));
  std::filesystem::create_directories(dir.File("face/7"));  // no checkpoint inside
  EXPECT_EQ(ListVersions(dir.path(), "face"), (std::vector<int64_t>{1, 2}));
  absl::StatusOr<LoadedCheckpoint> latest = ReadLatestVersion(dir.path(), "face");
  ASSERT_TRUE(latest.ok()) << latest.status();
  EXPECT_EQ(latest->version, 2);
  EXPECT_EQ(latest->checkpoint.config.at("note"), "second");
  for (const auto& e : std::filesystem::directory_iterator(dir.File("face"))) {
    EXPECT_EQ(e.path().filename().string().find(".tmp-2"), std::string::npos)
        << "temp folder left behind";
  }
}

TEST(ModelDir, CorruptNewestVersionIsReportedNotHalfLoaded) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "m", 0, MakeCheckpoint()).ok());
  ASSERT_TRUE(PublishVersion(dir.path(), "m", 0, MakeCheckpoint()).ok());
  const std::string p = VersionPath(dir.path(), "m", 2) + "/model.ckpt";
  absl::StatusOr<std::string> bytes = ReadFile(p);
  ASSERT_TRUE(bytes.ok());
  ASSERT_TRUE(WriteFileAtomic(p, bytes->substr(0, bytes->size() / 2)).ok());
  absl::StatusOr<LoadedCheckpoint> latest = ReadLatestVersion(dir.path(), "m");
  EXPECT_EQ(latest.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_NE(latest.status().message().find(p), std::string::npos) << latest.status();
}

// A disk that fails fsync: nothing half-written is left to be served.
absl::Status FailFileSync(const std::string& path) {
  return path.find("model.ckpt") != std::string::npos ? absl::DataLossError("injected")
                                                      : absl::OkStatus();
}
// Only the last step fails: the model folder's fsync after the rename.
absl::Status FailModelDirSync(const std::string& path) {
  return path.size() >= 2 && path.compare(path.size() - 2, 2, "/m") == 0
             ? absl::DataLossError("injected")
             : absl::OkStatus();
}

bool HasTemporaries(const std::string& dir) {
  for (const auto& e : std::filesystem::directory_iterator(dir))
    if (e.path().filename().string().rfind(".tmp-", 0) == 0) return true;
  return false;
}

TEST(ModelDir, AFailedCheckpointFsyncPublishesNothingAndCleansUp) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "m", 0, MakeCheckpoint()).ok());
  SetSyncFaultHookForTesting(&FailFileSync);
  absl::StatusOr<int64_t> v = PublishVersion(dir.path(), "m", 0, MakeCheckpoint());
  SetSyncFaultHookForTesting(nullptr);
  ASSERT_FALSE(v.ok());
  EXPECT_NE(v.status().message().find("cannot fsync"), std::string::npos) << v.status();
  EXPECT_NE(v.status().message().find("model.ckpt"), std::string::npos) << v.status();
  EXPECT_EQ(ListVersions(dir.path(), "m"), (std::vector<int64_t>{1})) << "version 1 still serves";
  EXPECT_FALSE(HasTemporaries(dir.File("m"))) << "the failed publish left its folder";
  // The disk recovers: the next publish takes the same number.
  absl::StatusOr<int64_t> again = PublishVersion(dir.path(), "m", 0, MakeCheckpoint());
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(*again, 2);
}

TEST(ModelDir, AFailedFinalFsyncSaysTheVersionIsLive) {
  testing_util::TempDir dir;
  SetSyncFaultHookForTesting(&FailModelDirSync);
  absl::StatusOr<int64_t> v = PublishVersion(dir.path(), "m", 0, MakeCheckpoint());
  SetSyncFaultHookForTesting(nullptr);
  ASSERT_EQ(v.status().code(), absl::StatusCode::kDataLoss) << v.status();
  EXPECT_NE(v.status().message().find("is live"), std::string::npos) << v.status();
  // It is: readers see and load it.
  EXPECT_EQ(ListVersions(dir.path(), "m"), (std::vector<int64_t>{1}));
  EXPECT_TRUE(ReadLatestVersion(dir.path(), "m").ok());
  EXPECT_FALSE(HasTemporaries(dir.File("m")));
}

}  // namespace
}  // namespace undriven
