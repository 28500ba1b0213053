#include <string>

#include "engine/util/bytes.h"
#include "engine/util/crc32.h"
#include "engine/util/file.h"
#include "engine/util/random.h"
#include "gtest/gtest.h"
#include "test_util.h"

namespace undriven {
namespace {

TEST(Crc32, MatchesTheStandardCheckValue) {
  EXPECT_EQ(Crc32("123456789"), 0xCBF43926u);
  EXPECT_EQ(Crc32(""), 0u);
  EXPECT_EQ(Crc32("6789", Crc32("12345")), Crc32("123456789"));
}

// The textbook bit-at-a-time CRC-32, to check the library's fast one against.
uint32_t BitwiseCrc32(absl::string_view data) {
  uint32_t c = 0xFFFFFFFFu;
  for (unsigned char ch : data) {
    c ^= ch;
    for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
  }
  return ~c;
}

TEST(Crc32, LongInputsAndAnySplitMatchTheBitwiseDefinition) {
  Rng rng(5);
  std::string data(1 << 20 | 13, '\0');
  for (char& ch : data) ch = static_cast<char>(rng.Below(256));
  const uint32_t want = BitwiseCrc32(data);
  EXPECT_EQ(Crc32(data), want);
  for (size_t split : {size_t{1}, size_t{7}, size_t{4096}, data.size() - 3}) {
    absl::string_view v(data);
    EXPECT_EQ(Crc32(v.substr(split), Crc32(v.substr(0, split))), want) << split;
  }
}

TEST(Bytes, RoundTripsEveryType) {
  ByteWriter w;
  w.U8(7);
  w.U32(0xDEADBEEF);
  w.U64(1ull << 40);
  w.F32(-1.5f);
  w.F64(3.25);
  w.Str("hello");
  const float arr[] = {1, 2, 3};
  w.F32Array(arr, 3);
  ByteReader r(w.bytes());
  uint8_t a;
  uint32_t b;
  uint64_t c;
  float d;
  double e;
  std::string s;
  std::vector<float> v;
  ASSERT_TRUE(r.U8(&a) && r.U32(&b) && r.U64(&c) && r.F32(&d) && r.F64(&e) && r.Str(&s) &&
              r.F32Array(&v));
  EXPECT_EQ(a, 7);
  EXPECT_EQ(b, 0xDEADBEEFu);
  EXPECT_EQ(c, 1ull << 40);
  EXPECT_EQ(d, -1.5f);
  EXPECT_EQ(e, 3.25);
  EXPECT_EQ(s, "hello");
  EXPECT_EQ(v, (std::vector<float>{1, 2, 3}));
  EXPECT_EQ(r.remaining(), 0u);
}

TEST(Bytes, ReaderRefusesToReadPastTheEnd) {
  ByteWriter w;
  w.U32(1000);  // claims a 1000-byte string, has none
  ByteReader r(w.bytes());
  std::string s;
  EXPECT_FALSE(r.Str(&s));
  EXPECT_FALSE(r.ok());
  ByteWriter w2;
  w2.U64(1ull << 62);  // absurd array length
  ByteReader r2(w2.bytes());
  std::vector<float> v;
  EXPECT_FALSE(r2.F32Array(&v));
  EXPECT_TRUE(v.empty());
  ByteWriter w3;
  const float three[] = {1, 2, 3};
  w3.F32Array(three, 3);
  ByteReader r3(w3.bytes());
  uint64_t n;
  float out[4] = {9, 9, 9, 9};
  ASSERT_TRUE(r3.U64(&n));
  EXPECT_FALSE(r3.F32Values(4, out));  // one more than there is
  EXPECT_FALSE(r3.ok());
  EXPECT_EQ(out[0], 9);  // nothing written
}

TEST(File, AtomicWriteReplacesWholeFile) {
  testing_util::TempDir dir;
  const std::string p = dir.File("x.bin");
  ASSERT_TRUE(WriteFileAtomic(p, "first").ok());
  ASSERT_TRUE(WriteFileAtomic(p, "second version").ok());
  absl::StatusOr<std::string> got = ReadFile(p);
  ASSERT_TRUE(got.ok());
  EXPECT_EQ(*got, "second version");
  EXPECT_FALSE(std::filesystem::exists(p + ".tmp." + std::to_string(::getpid())));
}

TEST(File, ReadsLargeFilesWhole) {
  testing_util::TempDir dir;
  const std::string p = dir.File("big.bin");
  Rng rng(3);
  std::string data(3 * 1000 * 1000 + 7, '\0');
  for (char& ch : data) ch = static_cast<char>(rng.Below(256));
  ASSERT_TRUE(WriteFileAtomic(p, data).ok());
  absl::StatusOr<std::string> got = ReadFile(p);
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_TRUE(*got == data);
  ASSERT_TRUE(WriteFileAtomic(p, "").ok());
  got = ReadFile(p);
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(*got, "");
}

TEST(File, ReadsFilesWhoseSizeIsNotKnownAhead) {
  // procfs reports size 0 and makes the contents on read.
  absl::StatusOr<std::string> got = ReadFile("/proc/self/status");
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_NE(got->find("Name:"), std::string::npos);
}

TEST(File, MissingFileIsNotFoundAndNamesThePath) {
  absl::StatusOr<std::string> got = ReadFile("/nonexistent/undriven/file");
  EXPECT_EQ(got.status().code(), absl::StatusCode::kNotFound);
  EXPECT_NE(got.status().message().find("/nonexistent/undriven/file"), std::string::npos);
}

TEST(Rng, IsDeterministicAndUnbiasedEnough) {
  Rng a(42), b(42), c(43);
  for (int i = 0; i < 100; ++i) EXPECT_EQ(a.Next(), b.Next());
  EXPECT_NE(Rng(42).Next(), c.Next());
  Rng r(1);
  std::vector<int> counts(10, 0);
  double sum = 0, sq = 0;
  for (int i = 0; i < 100000; ++i) {
    ++counts[r.Below(10)];
    double n = r.Normal();
    sum += n;
    sq += n * n;
  }
  for (int c10 : counts) EXPECT_NEAR(c10, 10000, 500);
  EXPECT_NEAR(sum / 100000, 0.0, 0.02);
  EXPECT_NEAR(sq / 100000, 1.0, 0.03);
}

}  // namespace
}  // namespace undriven
