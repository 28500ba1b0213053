// Avatar bridges: the Live Link Face datagram, byte by byte; OSC both ways.
#include <array>
#include <cmath>
#include <cstring>
#include <map>

#include "client/livelink_udp.h"
#include "client/osc.h"
#include "client/terminal_view.h"
#include "client/vmc.h"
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

// The default device id has the app's shape: PyLiveLinkFace reads exactly
// 36 bytes of it and finds the subject's length at byte 41.
TEST(LiveLinkFace, DefaultDeviceIdIsAStableUuidPerSubject) {
  const std::string id = DefaultLiveLinkDeviceId("Undriven");
  EXPECT_TRUE(IsUuidShaped(id)) << id;
  EXPECT_EQ(id.size(), 36u);
  EXPECT_EQ(id[14], '5') << id;                                          // version 5
  EXPECT_NE(std::string("89AB").find(id[19]), std::string::npos) << id;  // RFC 4122 variant
  EXPECT_EQ(DefaultLiveLinkDeviceId("Undriven"), id);
  EXPECT_NE(DefaultLiveLinkDeviceId("Second"), id);
  EXPECT_FALSE(IsUuidShaped("undriven"));
  EXPECT_FALSE(IsUuidShaped(std::string(36, 'A')));
  EXPECT_FALSE(IsUuidShaped("5F3C1E2A-0B4D-5E6F-8A9B-0C1D2E3F4G5H"));  // G, H are not hex

  LiveLinkFaceFrame f;
  f.device_id = id;
  f.subject = "Undriven";
  absl::StatusOr<std::string> p = EncodeLiveLinkFacePacket(f);
  ASSERT_TRUE(p.ok()) << p.status();
  EXPECT_EQ(p->substr(5, 36), id);
  EXPECT_EQ(U32At(*p, 41), 8u);  // where PyLiveLinkFace reads the subject's length
  EXPECT_EQ(p->substr(45, 8), "Undriven");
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

// OSC 1.0: strings NUL-terminated and padded to 4 bytes, big-endian numbers,
// bundles with "#bundle", a time tag and size-prefixed elements.
TEST(Osc, MessagesAndBundlesFollowTheSpec) {
  OscMessage m("/VMC/Ext/Blend/Val");  // 18 bytes -> 20 with 2 NULs
  m.String("Joy").Float(1.0f).Int(-2);
  const std::string e = m.Encode();
  const std::string want = std::string("/VMC/Ext/Blend/Val\0\0", 20) +
                           std::string(",sfi\0\0\0\0", 8) + std::string("Joy\0", 4) +
                           std::string("\x3f\x80\x00\x00", 4) + std::string("\xff\xff\xff\xfe", 4);
  EXPECT_EQ(e, want);
  // An address whose length is a multiple of 4 still gets a terminator.
  EXPECT_EQ(OscMessage("/abc").Encode(), std::string("/abc\0\0\0\0,\0\0\0", 12));
  const std::string b = EncodeOscBundle({e, e}, kOscImmediately);
  ASSERT_EQ(b.size(), 16 + 2 * (4 + e.size()));
  EXPECT_EQ(b.substr(0, 8), std::string("#bundle\0", 8));
  EXPECT_EQ(b.substr(8, 8), std::string("\0\0\0\0\0\0\0\x01", 8));
  EXPECT_EQ(U32At(b, 16), e.size());
  EXPECT_EQ(b.substr(20, e.size()), e);
  // 1970-01-01 is 2,208,988,800 s after 1900 (NTP's epoch); half a second is 2^31.
  EXPECT_EQ(OscTimeTag(0.5), (uint64_t{2208988800u} << 32) | 0x80000000u);
}

// Known poses in Unity's frame: Quaternion.Euler(0, 90, 0) is a quarter
// turn about Y; Euler(30, 0, 0) about X; the composition applies Z, X, Y.
TEST(Vmc, EulerAnglesBecomeUnityQuaternions) {
  const float h = static_cast<float>(std::sqrt(0.5));
  std::array<float, 4> q = UnityEulerToQuaternion(0, static_cast<float>(M_PI / 2), 0);
  EXPECT_NEAR(q[0], 0, 1e-6);
  EXPECT_NEAR(q[1], h, 1e-6);
  EXPECT_NEAR(q[2], 0, 1e-6);
  EXPECT_NEAR(q[3], h, 1e-6);
  q = UnityEulerToQuaternion(static_cast<float>(M_PI / 6), 0, 0);
  EXPECT_NEAR(q[0], std::sin(M_PI / 12), 1e-6);
  EXPECT_NEAR(q[3], std::cos(M_PI / 12), 1e-6);
  // Euler(90, 90, 0) = qY(90) * qX(90) = (0.5, 0.5, -0.5, 0.5).
  q = UnityEulerToQuaternion(static_cast<float>(M_PI / 2), static_cast<float>(M_PI / 2), 0);
  EXPECT_NEAR(q[0], 0.5, 1e-6);
  EXPECT_NEAR(q[1], 0.5, 1e-6);
  EXPECT_NEAR(q[2], -0.5, 1e-6);
  EXPECT_NEAR(q[3], 0.5, 1e-6);
}

TEST(Vmc, Vrm0BlinksSplitIntoBothAndTheRestOfEachEye) {
  absl::StatusOr<VmcFaceMapper> m =
      VmcFaceMapper::Create({"EyeBlinkLeft", "EyeBlinkRight", "JawOpen"}, VmcBlendNames::kVrm0);
  ASSERT_TRUE(m.ok()) << m.status();
  const float v[3] = {0.9f, 0.6f, 1.4f};
  std::map<std::string, float> got;
  for (const OscMessage& msg : m->Frame(v, 0)) {
    if (msg.address() != "/VMC/Ext/Blend/Val") continue;
    const std::string e = msg.Encode();
    const size_t name_at = 24;  // after the 20-byte address and ",sf\0"
    const std::string name(e.c_str() + name_at);
    got[name] = F32At(e, e.size() - 4);
  }
  EXPECT_FLOAT_EQ(got["Blink"], 0.6f);
  EXPECT_NEAR(got["Blink_L"], 0.3f, 1e-6);
  EXPECT_FLOAT_EQ(got["Blink_R"], 0.0f);
  EXPECT_FLOAT_EQ(got["A"], 1.0f);    // clamped to [0, 1]
  EXPECT_FLOAT_EQ(got["Joy"], 0.0f);  // no source channel: 0
  EXPECT_EQ(VmcFaceMapper::Create({"HeadYaw"}, VmcBlendNames::kArkit).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// Face mode's bones carry a humanoid's rest offsets, not (0, 0, 0): a
// receiver that applies the Performer's bone positions keeps the head above
// the neck and the eyes in the head, left eye to the avatar's left (-X).
TEST(Vmc, FaceBonesCarryRestOffsets) {
  absl::StatusOr<VmcFaceMapper> m =
      VmcFaceMapper::Create({"JawOpen", "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw",
                             "LeftEyePitch", "RightEyeYaw", "RightEyePitch"},
                            VmcBlendNames::kArkit);
  ASSERT_TRUE(m.ok()) << m.status();
  const float v[8] = {0.5f, 0.1f, 0.2f, 0.0f, 0.05f, 0.0f, 0.05f, 0.0f};
  std::map<std::string, std::array<float, 3>> pos;
  for (const OscMessage& msg : m->Frame(v, 0)) {
    absl::StatusOr<std::vector<OscReceived>> d = DecodeOscPacket(msg.Encode());
    ASSERT_TRUE(d.ok()) << d.status();
    const OscReceived& r = d->front();
    if (r.address != "/VMC/Ext/Bone/Pos") continue;
    ASSERT_EQ(r.args.size(), 8u);
    pos[r.args[0].s] = {r.args[1].f, r.args[2].f, r.args[3].f};
  }
  ASSERT_EQ(pos.size(), 3u);
  EXPECT_EQ(pos["Head"], kVmcHeadRestPosition);
  EXPECT_GT(pos["Head"][1], 0.05f);  // above the neck
  EXPECT_EQ(pos["LeftEye"], kVmcLeftEyeRestPosition);
  EXPECT_EQ(pos["RightEye"], kVmcRightEyeRestPosition);
  EXPECT_LT(pos["LeftEye"][0], 0.0f);
  EXPECT_GT(pos["RightEye"][0], 0.0f);
  EXPECT_GT(pos["LeftEye"][2], 0.0f);  // in front of the head's centre
}

// The terminal view names the channels that move most, each once.
TEST(TerminalView, ShowsTheMostMovingChannelsOnceEach) {
  MovingChannels ch(5);
  const float f0[5] = {9, 9, 9, 1, 0};  // first frame: the largest values
  EXPECT_EQ(ch.Next(f0), (std::vector<int>{0, 1, 2}));
  // Channel 3 moves fast, 4 slowly, the large ones stand still.
  for (int t = 1; t <= 10; ++t) {
    const float f[5] = {9, 9, 9, 1 + 0.5f * (t % 2), 0.01f * t};
    const std::vector<int>& shown = ch.Next(f);
    ASSERT_EQ(shown.size(), 3u);
    EXPECT_EQ(shown[0], 3) << t;
    EXPECT_EQ(shown[1], 4) << t;
    EXPECT_EQ(shown[2], 0) << t;  // a tie among the still ones: the lowest index
  }
  EXPECT_FLOAT_EQ(ch.change(4), 0.01f);
  std::vector<std::string> names = {"a", "b", "c", "d", "e"};
  const float f[5] = {9, 9, 9, 1, 0.11f};
  const std::string line = FrameLine(12, 0.4, 3, 1, names, f, &ch);
  EXPECT_EQ(line.substr(0, 32), "#12     t=  0.400s token   3 v1 ");
  EXPECT_NE(line.find(" d=1.000(+0.000) e=0.110(+0.010) a=9.000(+0.000)"), std::string::npos)
      << line;
  // Fewer channels than asked for: every one, once.
  MovingChannels two(2);
  const float g[2] = {1, 2};
  EXPECT_EQ(two.Next(g), (std::vector<int>{1, 0}));
}

// What we encode, DecodeOscPacket reads back: messages, bundles in bundles.
TEST(Osc, DecoderReadsMessagesAndNestedBundles) {
  OscMessage a("/VMC/Ext/Blend/Val");
  a.String("JawOpen").Float(0.75f);
  OscMessage b("/VMC/Ext/OK");
  b.Int(-7);
  const std::string inner = EncodeOscBundle({b.Encode()}, kOscImmediately);
  const std::string packet = EncodeOscBundle({a.Encode(), inner}, OscTimeTag(1e9));
  absl::StatusOr<std::vector<OscReceived>> got = DecodeOscPacket(packet);
  ASSERT_TRUE(got.ok()) << got.status();
  ASSERT_EQ(got->size(), 2u);
  EXPECT_EQ((*got)[0].address, "/VMC/Ext/Blend/Val");
  ASSERT_EQ((*got)[0].args.size(), 2u);
  EXPECT_EQ((*got)[0].args[0].s, "JawOpen");
  EXPECT_EQ((*got)[0].args[1].type, 'f');
  EXPECT_EQ((*got)[0].args[1].f, 0.75f);
  EXPECT_EQ((*got)[1].address, "/VMC/Ext/OK");
  EXPECT_EQ((*got)[1].args[0].i, -7);
  // OSC 1.0 lets a message omit its type tags.
  got = DecodeOscPacket(std::string("/abc\0\0\0\0", 8));
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_TRUE((*got)[0].args.empty());
}

TEST(Osc, MalformedPacketsNameTheByteAndTheProblem) {
  OscMessage m("/VMC/Ext/Blend/Val");
  m.String("JawOpen").Float(0.5f);
  const std::string good = m.Encode();
  struct Case {
    std::string packet, want;
  } cases[] = {
      {"", "empty element"},
      {"abcd", "must start with '/'"},
      {"/abc", "without a NUL"},
      {std::string("/a\0x", 4), "padding is not NUL"},
      {good.substr(0, good.size() - 2), "truncated"},
      {good + std::string(4, '\0'), "bytes after the arguments"},
      {std::string("/a\0\0,d\0\0", 8) + std::string(8, '\0'), "argument type 'd'"},
      {std::string("/a\0\0x\0\0\0", 8), "must start with ','"},
      {std::string("#bundle\0", 8) + std::string(8, '\0') + std::string("\0\0\0\x09", 4),
       "bundle element of 9 bytes"},
      {std::string("#bundlf\0", 8) + std::string(8, '\0'), "is not #bundle"},
  };
  for (const Case& c : cases) {
    absl::StatusOr<std::vector<OscReceived>> got = DecodeOscPacket(c.packet);
    ASSERT_FALSE(got.ok()) << c.want;
    EXPECT_EQ(got.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(got.status().message().find(c.want), absl::string_view::npos) << got.status();
    EXPECT_NE(got.status().message().find("byte "), absl::string_view::npos) << got.status();
  }
  // Nine bundles deep is refused, not recursed into without bound.
  std::string nested = good;
  for (int d = 0; d < 9; ++d) nested = EncodeOscBundle({nested}, kOscImmediately);
  EXPECT_FALSE(DecodeOscPacket(nested).ok());
}

TEST(Vmc, QuaternionToEulerInvertsUnityEuler) {
  for (float pitch : {-1.2f, -0.3f, 0.0f, 0.4f, 1.1f}) {
    for (float yaw : {-2.5f, -0.2f, 0.0f, 0.7f, 3.0f}) {
      for (float roll : {-1.0f, 0.0f, 0.5f}) {
        const std::array<float, 3> e =
            UnityQuaternionToEuler(UnityEulerToQuaternion(pitch, yaw, roll));
        EXPECT_NEAR(e[0], pitch, 1e-5);
        EXPECT_NEAR(e[1], yaw, 1e-5);
        EXPECT_NEAR(e[2], roll, 1e-5);
      }
    }
  }
}

// A tracker's frame: values by ARKit name in any case, completed by Apply;
// the head bone becomes HeadYaw / HeadPitch / HeadRoll; other traffic and
// unknown names are counted, not applied.
TEST(Vmc, TrackerMessagesBecomeFramesInFeatureOrder) {
  const std::vector<std::string> names = {"EyeBlinkLeft", "JawOpen", "HeadYaw", "HeadPitch",
                                          "HeadRoll"};
  absl::StatusOr<VmcTrackerInput> in = VmcTrackerInput::Create(names);
  ASSERT_TRUE(in.ok()) << in.status();
  auto val = [](const char* n, float v) {
    OscReceived m{"/VMC/Ext/Blend/Val", {}};
    m.args.resize(2);
    m.args[0].type = 's';
    m.args[0].s = n;
    m.args[1].type = 'f';
    m.args[1].f = v;
    return m;
  };
  EXPECT_FALSE(in->Add(val("jawOpen", 0.8f)));       // camelCase, as ARKit itself names it
  EXPECT_FALSE(in->Add(val("EyeBlinkLeft", 1.7f)));  // clamped to [0, 1]
  EXPECT_FALSE(in->Add(val("Joy", 1.0f)));           // not a feature: ignored
  OscReceived head{"/VMC/Ext/Bone/Pos", {}};
  head.args.resize(8);
  head.args[0].type = 's';
  head.args[0].s = "Head";
  const std::array<float, 4> q = UnityEulerToQuaternion(0.2f, -0.4f, 0.1f);
  for (int i = 1; i < 8; ++i) head.args[i].type = 'f';
  for (int i = 0; i < 4; ++i) head.args[4 + i].f = q[i];
  EXPECT_FALSE(in->Add(head));
  EXPECT_EQ(in->frames(), 0);
  EXPECT_TRUE(in->Add(OscReceived{"/VMC/Ext/Blend/Apply", {}}));
  EXPECT_EQ(in->frames(), 1);
  const std::vector<float>& f = in->frame();
  EXPECT_FLOAT_EQ(f[0], 1.0f);
  EXPECT_FLOAT_EQ(f[1], 0.8f);
  EXPECT_NEAR(f[2], -0.4f, 1e-5);  // yaw
  EXPECT_NEAR(f[3], 0.2f, 1e-5);   // pitch
  EXPECT_NEAR(f[4], 0.1f, 1e-5);   // roll
  EXPECT_EQ(in->ignored(), 1);
  // A later frame keeps what the tracker did not resend.
  EXPECT_FALSE(in->Add(val("JawOpen", 0.1f)));
  EXPECT_TRUE(in->Add(OscReceived{"/VMC/Ext/Blend/Apply", {}}));
  EXPECT_FLOAT_EQ(in->frame()[0], 1.0f);
  EXPECT_FLOAT_EQ(in->frame()[1], 0.1f);
  // Wrong argument types are ignored too.
  OscReceived bad{"/VMC/Ext/Blend/Val", {}};
  bad.args.resize(1);
  EXPECT_FALSE(in->Add(bad));
  EXPECT_EQ(in->ignored(), 2);
  EXPECT_FALSE(VmcTrackerInput::Create({"root_height", "Hips_r6_0"}).ok());
}

TEST(UdpReceiver, BindsAFreePortAndReceivesWhatIsSent) {
  absl::StatusOr<UdpReceiver> rx = UdpReceiver::Open("127.0.0.1:0");
  ASSERT_TRUE(rx.ok()) << rx.status();
  ASSERT_GT(rx->port(), 0);
  std::string d;
  EXPECT_FALSE(rx->Receive(10, &d));
  absl::StatusOr<UdpSender> tx = UdpSender::Open("127.0.0.1:" + std::to_string(rx->port()));
  ASSERT_TRUE(tx.ok());
  ASSERT_TRUE(tx->Send(std::string("hello")).ok());
  ASSERT_TRUE(rx->Receive(1000, &d));
  EXPECT_EQ(d, "hello");
  // The port is taken now: a second bind names the address.
  absl::StatusOr<UdpReceiver> again = UdpReceiver::Open("127.0.0.1:" + std::to_string(rx->port()));
  ASSERT_FALSE(again.ok());
  EXPECT_NE(again.status().message().find("cannot listen on 127.0.0.1:"), absl::string_view::npos);
}

}  // namespace
}  // namespace undriven
