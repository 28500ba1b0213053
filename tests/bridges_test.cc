// Avatar bridges: the Live Link Face datagram, byte by byte.
#include <cstring>

#include "client/livelink_udp.h"
#include "gtest/gtest.h"

namespace undriven {
namespace {

uint32_t U32At(const std::string& s, size_t at) {
  uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v = v << 8 | static_cast<unsigned char>(s[at + i]);
  return v;
}
float F32At(const std::string& s, size_t at) {
  const uint32_t bits = U32At(s, at);
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

TEST(LiveLinkFace, PacketIsVersionSixBigEndianInTheAppsOrder) {
  LiveLinkFaceFrame f;
  f.device_id = "dev";
  f.subject = "Sub";
  f.frame = 0x01020304;
  f.subframe = 0.5f;
  f.fps_numerator = 30;
  f.fps_denominator = 1;
  for (int i = 0; i < kLiveLinkFaceValues; ++i) f.values[i] = i / 100.0f;
  absl::StatusOr<std::string> p = EncodeLiveLinkFacePacket(f);
  ASSERT_TRUE(p.ok()) << p.status();
  ASSERT_EQ(p->size(), 1u + 4 + 3 + 4 + 3 + 16 + 1 + 61 * 4);
  EXPECT_EQ(static_cast<unsigned char>((*p)[0]), 6);
  EXPECT_EQ(U32At(*p, 1), 3u);
  EXPECT_EQ(p->substr(5, 3), "dev");
  EXPECT_EQ(U32At(*p, 8), 3u);
  EXPECT_EQ(p->substr(12, 3), "Sub");
  EXPECT_EQ(static_cast<unsigned char>((*p)[15]), 0x01);  // frame, most significant byte first
  EXPECT_EQ(static_cast<unsigned char>((*p)[18]), 0x04);
  EXPECT_EQ(F32At(*p, 19), 0.5f);
  EXPECT_EQ(U32At(*p, 23), 30u);
  EXPECT_EQ(U32At(*p, 27), 1u);
  EXPECT_EQ(static_cast<unsigned char>((*p)[31]), 61);
  for (int i = 0; i < kLiveLinkFaceValues; ++i) EXPECT_EQ(F32At(*p, 32 + 4 * i), i / 100.0f) << i;

  f.subject = "";
  EXPECT_EQ(EncodeLiveLinkFacePacket(f).status().code(), absl::StatusCode::kInvalidArgument);
  f.subject = std::string(257, 'x');
  EXPECT_NE(EncodeLiveLinkFacePacket(f).status().message().find("subject must be 1..256 bytes"),
            std::string::npos);
}

TEST(LiveLinkFace, MappingFollowsNamesAndRefusesNonFaces) {
  EXPECT_STREQ(LiveLinkFaceOrder()[15], "JawRight");  // the app's order, not Unreal's enum
  EXPECT_STREQ(LiveLinkFaceOrder()[21], "MouthRight");
  EXPECT_STREQ(LiveLinkFaceOrder()[52], "HeadYaw");
  absl::StatusOr<std::array<int, kLiveLinkFaceValues>> m =
      LiveLinkFaceMapping({"JawOpen", "Other", "EyeBlinkLeft", "HeadYaw"});
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_EQ((*m)[0], 2);
  EXPECT_EQ((*m)[17], 0);
  EXPECT_EQ((*m)[52], 3);
  EXPECT_EQ((*m)[1], -1);
  absl::StatusOr<std::array<int, kLiveLinkFaceValues>> body =
      LiveLinkFaceMapping({"root_height", "joint_Hips_r0"});
  EXPECT_EQ(body.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(body.status().message().find("face model"), std::string::npos);
}

TEST(UdpSender, BadAddressesAreNamed) {
  for (const char* bad : {"nohost", "127.0.0.1:0", "127.0.0.1:99999", "[::1:5", "host:port"}) {
    absl::StatusOr<UdpSender> s = UdpSender::Open(bad);
    EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_FALSE(s.status().message().empty()) << bad;
  }
  EXPECT_TRUE(UdpSender::Open("127.0.0.1:11111").ok());
}

}  // namespace
}  // namespace undriven
