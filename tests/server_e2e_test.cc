// The service over loopback: a real server on port 0, the C++ client library.
#include <chrono>
#include <cmath>
#include <set>
#include <thread>

#include "client/client.h"
#include "engine/checkpoint/model_dir.h"
#include "engine/vqvae/vqvae.h"
#include "grpcpp/health_check_service_interface.h"
#include "gtest/gtest.h"
#include "proto/grpc/health/v1/health.grpc.pb.h"
#include "server/server.h"
#include "test_model.h"
#include "test_server.h"
#include "test_util.h"

namespace undriven {
namespace {

class E2eTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(PublishVersion(dir_.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
    ServerOptions o =
        testing_util::LoopbackServerOptions(dir_.path());  // reloads by admin call only
    o.engine.max_sessions = 8;
    o.engine.outbox_frames = 32;
    server_ = std::make_unique<UndrivenServer>(o);
    absl::StatusOr<int> port = server_->Start();
    ASSERT_TRUE(port.ok()) << port.status();
    port_ = *port;
    channel_ =
        grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials());
    ClientOptions co;
    co.admin_channel = grpc::CreateChannel(absl::StrCat("127.0.0.1:", server_->admin_port()),
                                           grpc::InsecureChannelCredentials());
    client_ = std::make_unique<MotionClient>(channel_, co);
  }
  void TearDown() override { server_->Shutdown(absl::ZeroDuration()); }

  v1::CreateSessionRequest Unpaced(v1::Mode mode = v1::MODE_AUTO_RANDOM) {
    v1::CreateSessionRequest r;
    r.set_mode(mode);
    r.set_unpaced(true);
    r.set_seed(3);
    return r;
  }

  struct Received {
    v1::StreamHeader header;
    std::vector<uint64_t> seq;
    std::vector<double> time;
    std::vector<int> token;
    std::vector<int64_t> version;
    std::vector<int> chunk_frames;  // frames per message, in order
    absl::Status status;
  };
  // Reads `frames` frames (then cancels) or to the end of the stream.
  Received Read(const std::string& session, size_t frames,
                const std::function<void(size_t)>& each = nullptr) {
    Received r;
    r.status = client_->Subscribe(
        session, [&](const v1::StreamHeader& h) { r.header = h; },
        [&](const v1::FrameChunk& ch) {
          r.chunk_frames.push_back(ch.time_codes_size());
          for (int i = 0; i < ch.time_codes_size(); ++i) {
            r.seq.push_back(ch.first_sequence() + i);
            r.time.push_back(ch.time_codes(i));
            r.token.push_back(ch.tokens(i));
            r.version.push_back(ch.model_version());
          }
          if (each) each(r.seq.size());
          return r.seq.size() < frames;
        });
    return r;
  }

  // Bounded wait for a condition that crosses threads (gRPC cancellation).
  template <typename F>
  bool Eventually(F cond) {
    for (int i = 0; i < 200; ++i) {
      if (cond()) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return cond();
  }

  testing_util::TempDir dir_;
  std::unique_ptr<UndrivenServer> server_;
  int port_ = 0;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<MotionClient> client_;
};

TEST_F(E2eTest, HealthReflectsTheLoadedModel) {
  auto stub = grpc::health::v1::Health::NewStub(channel_);
  grpc::ClientContext ctx;
  grpc::health::v1::HealthCheckRequest req;
  req.set_service("undriven.v1.MotionService");
  grpc::health::v1::HealthCheckResponse resp;
  ASSERT_TRUE(stub->Check(&ctx, req, &resp).ok());
  EXPECT_EQ(resp.status(), grpc::health::v1::HealthCheckResponse::SERVING);
}

// A second server on a port in use fails to start, naming the address (gRPC's
// default SO_REUSEPORT would let it share the port and take half the
// connections); the first keeps serving.
TEST_F(E2eTest, ASecondServerOnAPortInUseFailsAndTheFirstKeepsServing) {
  for (bool admin : {false, true}) {
    ServerOptions o = testing_util::LoopbackServerOptions(dir_.path());
    const std::string taken = absl::StrCat("127.0.0.1:", admin ? server_->admin_port() : port_);
    (admin ? o.admin_address : o.address) = taken;
    UndrivenServer second(o);
    absl::StatusOr<int> started = second.Start();
    ASSERT_FALSE(started.ok()) << "started on " << taken;
    EXPECT_NE(started.status().message().find("cannot listen on "), std::string::npos)
        << started.status();
    EXPECT_NE(started.status().message().find(taken), std::string::npos) << started.status();
    second.Shutdown(absl::ZeroDuration());
  }
  absl::StatusOr<v1::ModelInfo> info = client_->GetModelInfo("face");
  EXPECT_TRUE(info.ok()) << info.status();
}

TEST_F(E2eTest, ModelInfoDescribesTheModel) {
  absl::StatusOr<v1::ModelInfo> info = client_->GetModelInfo("");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->name(), "face");
  EXPECT_EQ(info->version(), 1);
  EXPECT_EQ(info->dim(), 4);
  EXPECT_EQ(info->codebook_size(), 8);
  EXPECT_TRUE(info->has_token_prior());
  EXPECT_EQ(client_->GetModelInfo("nope").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(E2eTest, SubscribeStreamsHeaderThenGaplessFramesThenStatus) {
  absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(Unpaced());
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->header().feature_names_size(), 4);
  Received r = Read(s->session_id(), 200);
  EXPECT_EQ(r.header.session_id(), s->session_id());
  ASSERT_GE(r.seq.size(), 200u);
  for (size_t i = 1; i < r.seq.size(); ++i) {
    ASSERT_EQ(r.seq[i], r.seq[i - 1] + 1);
    ASSERT_NEAR(r.time[i] - r.time[i - 1], 1.0 / 30, 1e-9);
  }
  // Close ends a fresh subscription with an OK status after the queued frames.
  absl::StatusOr<v1::CreateSessionResponse> s2 = client_->CreateSession(Unpaced());
  ASSERT_TRUE(s2.ok());
  // Closed once the subscription is streaming (closing before it subscribes
  // would make Subscribe NOT_FOUND: a different case, tested elsewhere).
  std::thread closer;
  Received r2 = Read(s2->session_id(), 1u << 30, [&](size_t n) {
    if (n > 0 && !closer.joinable())
      closer = std::thread([&] { (void)client_->CloseSession(s2->session_id()); });
  });
  ASSERT_TRUE(closer.joinable());
  closer.join();
  EXPECT_TRUE(r2.status.ok()) << r2.status;
  EXPECT_EQ(client_->CloseSession(s2->session_id()).status().code(), absl::StatusCode::kNotFound);
}

TEST_F(E2eTest, PacedStreamCarriesItsRate) {
  v1::CreateSessionRequest req;
  req.set_fps(60);
  absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(req);
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(s->header().fps(), 60);
  Received r = Read(s->session_id(), 12);
  ASSERT_GE(r.time.size(), 12u);
  EXPECT_NEAR(r.time[11] - r.time[0], 11.0 / 60, 1e-9);
}

TEST_F(E2eTest, FramesPerMessageSendsGroupsAheadOfTime) {
  v1::CreateSessionRequest req;
  req.set_fps(60);
  req.set_frames_per_message(3);
  absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(req);
  ASSERT_TRUE(s.ok()) << s.status();
  Received r = Read(s->session_id(), 24);
  ASSERT_GE(r.seq.size(), 24u);
  for (size_t i = 1; i < r.seq.size(); ++i) ASSERT_EQ(r.seq[i], r.seq[i - 1] + 1);
  // Groups of 3 (several at once when a message catches up on a slow
  // reader); ahead-of-time generation: engine test.
  for (int n : r.chunk_frames) EXPECT_EQ(n % 3, 0) << n;
  req.set_frames_per_message(9);
  absl::StatusOr<v1::CreateSessionResponse> bad = client_->CreateSession(req);
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("frames_per_message"), std::string::npos) << bad.status();
}

TEST_F(E2eTest, PushedTokensAreHonoured) {
  absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(Unpaced(v1::MODE_TOKENS));
  ASSERT_TRUE(s.ok());
  absl::StatusOr<int64_t> q = client_->PushTokens(s->session_id(), {{2, 40}, {5, 40}}, false);
  ASSERT_TRUE(q.ok()) << q.status();
  Received r = Read(s->session_id(), 120);
  ASSERT_GE(r.token.size(), 80u);
  // Pushed before the first frame was generated, or just after: find the run.
  size_t first = 0;
  while (first < r.token.size() && r.token[first] != 2) ++first;
  ASSERT_LT(first + 80, r.token.size() + 1);
  for (size_t i = first; i < first + 40; ++i) EXPECT_EQ(r.token[i], 2);
  for (size_t i = first + 40; i < first + 80 && i < r.token.size(); ++i) EXPECT_EQ(r.token[i], 5);
  // Bad pushes get clear codes.
  EXPECT_EQ(client_->PushTokens(s->session_id(), {{99, 5}}, false).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->PushTokens("nope", {{1, 5}}, false).status().code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(client_->PushTokens(s->session_id(), {{1, 1 << 30}}, false).status().code(),
            absl::StatusCode::kResourceExhausted);
}

TEST_F(E2eTest, BadCreateRequestsAreRefused) {
  v1::CreateSessionRequest r;
  r.set_fps(1000);
  EXPECT_EQ(client_->CreateSession(r).status().code(), absl::StatusCode::kInvalidArgument);
  r.set_fps(30);
  r.add_initial_frames(1.0f);  // not a whole 4-value frame
  EXPECT_EQ(client_->CreateSession(r).status().code(), absl::StatusCode::kInvalidArgument);
  v1::CreateSessionRequest m;
  m.set_model("body");
  EXPECT_EQ(client_->CreateSession(m).status().code(), absl::StatusCode::kNotFound);
  v1::CreateSessionRequest bad_mode;
  bad_mode.set_mode(static_cast<v1::Mode>(42));
  EXPECT_EQ(client_->CreateSession(bad_mode).status().code(), absl::StatusCode::kInvalidArgument);
  Received r2 = Read("no-such-session", 1);
  EXPECT_EQ(r2.status.code(), absl::StatusCode::kNotFound);
}

TEST_F(E2eTest, OversizedRequestsAreRefusedWithoutHarm) {
  absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(Unpaced(v1::MODE_TOKENS));
  ASSERT_TRUE(s.ok());
  // 600k segments is ~6 MB on the wire: over the 4 MiB receive limit.
  std::vector<std::pair<int, int>> huge(600000, {1, 1});
  EXPECT_EQ(client_->PushTokens(s->session_id(), huge, false).status().code(),
            absl::StatusCode::kResourceExhausted);
  // The session and the server carry on.
  EXPECT_TRUE(client_->PushTokens(s->session_id(), {{1, 5}}, false).ok());
  Received r = Read(s->session_id(), 10);
  EXPECT_GE(r.seq.size(), 10u);
}

TEST_F(E2eTest, DriveStreamsTokensInAndFramesOutAndEndsWithTheStream) {
  v1::CreateSessionRequest create = Unpaced(v1::MODE_TOKENS);
  create.set_fallback_mode(v1::MODE_TOKENS);  // hold
  std::unique_ptr<MotionClient::Drive> d = client_->StartDrive(create);
  ASSERT_TRUE(d->Push({{4, 30}}, false));
  v1::FrameStreamMessage m;
  ASSERT_TRUE(d->Read(&m));
  ASSERT_TRUE(m.has_header());
  int fours = 0;
  while (fours < 40 && d->Read(&m)) {
    if (m.has_chunk()) {
      for (int t : m.chunk().tokens()) fours += t == 4;
    }
  }
  EXPECT_GE(fours, 40);
  EXPECT_EQ(server_->engine().num_sessions(), 1);
  // A bad push ends the drive with a status naming the problem.
  ASSERT_TRUE(d->Push({{77, 3}}, false));
  absl::Status final = absl::UnknownError("no status");
  while (d->Read(&m)) {
    if (m.has_status())
      final = absl::Status(static_cast<absl::StatusCode>(m.status().code()), m.status().message());
  }
  EXPECT_EQ(final.code(), absl::StatusCode::kInvalidArgument) << final;
  EXPECT_NE(final.message().find("token 77"), std::string::npos);
  d->Finish().IgnoreError();
  EXPECT_TRUE(Eventually([&] { return server_->engine().num_sessions() == 0; }));
}

TEST_F(E2eTest, AClientThatVanishesFreesItsDriveSession) {
  std::unique_ptr<MotionClient::Drive> d = client_->StartDrive(Unpaced());
  v1::FrameStreamMessage m;
  ASSERT_TRUE(d->Read(&m));
  EXPECT_TRUE(Eventually([&] { return server_->engine().num_sessions() == 1; }));
  d->Cancel();
  d.reset();
  EXPECT_TRUE(Eventually([&] { return server_->engine().num_sessions() == 0; }));
}

// Channels driven through a Drive stream arrive in its frames; a bad
// channels message ends the drive naming the channel; a client that
// vanishes mid-drive frees its session.
TEST_F(E2eTest, ADriveCarriesDrivenChannelsAndEndsWithItsClient) {
  v1::CreateSessionRequest create = Unpaced();
  // Driven from frame 0 (the test model's channel 1, JawOpen, at 0.42 from 0.3).
  v1::PushChannelsRequest* ic = create.mutable_initial_channels();
  ic->add_channels("JawOpen");
  for (int f = 0; f < 100; ++f) {
    ic->add_time_codes(f / 30.0);
    ic->add_values(0.42f);
  }
  std::unique_ptr<MotionClient::Drive> d = client_->StartDrive(create);
  v1::FrameStreamMessage m;
  ASSERT_TRUE(d->Read(&m));
  ASSERT_TRUE(m.has_header());
  int driven = 0, frames = 0;
  while (frames < 60 && d->Read(&m)) {
    if (!m.has_chunk()) continue;
    const int n = m.chunk().time_codes_size(), dim = m.chunk().values_size() / std::max(1, n);
    for (int i = 0; i < n; ++i, ++frames) driven += m.chunk().values(i * dim + 1) == 0.42f;
  }
  EXPECT_GE(driven, 30) << "of " << frames;
  v1::PushChannelsRequest bad;
  bad.add_channels("JawOpne");
  bad.add_values(0.1f);
  ASSERT_TRUE(d->PushChannels(bad));
  absl::Status final = absl::UnknownError("no status");
  while (d->Read(&m)) {
    if (m.has_status())
      final = absl::Status(static_cast<absl::StatusCode>(m.status().code()), m.status().message());
  }
  EXPECT_EQ(final.code(), absl::StatusCode::kInvalidArgument) << final;
  EXPECT_NE(final.message().find("unknown channel 'JawOpne'"), std::string::npos) << final;
  d->Finish().IgnoreError();
  EXPECT_TRUE(Eventually([&] { return server_->engine().num_sessions() == 0; }));
  // Mid-drive, the client goes away: its session goes with it.
  std::unique_ptr<MotionClient::Drive> gone = client_->StartDrive(Unpaced());
  ASSERT_TRUE(gone->Read(&m));
  v1::PushChannelsRequest ch;
  ch.add_channels("BrowInnerUp");
  ch.add_values(0.2f);
  ASSERT_TRUE(gone->PushChannels(ch));
  ASSERT_TRUE(gone->Read(&m));
  EXPECT_TRUE(Eventually([&] { return server_->engine().num_sessions() == 1; }));
  gone->Cancel();
  gone.reset();
  EXPECT_TRUE(Eventually([&] { return server_->engine().num_sessions() == 0; }));
}

TEST_F(E2eTest, ANewSubscriberTakesTheSessionOver) {
  // A client reconnecting before its old stream is gone: the newest
  // subscriber gets the frames, the old stream ends with ABORTED.
  absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(Unpaced());
  ASSERT_TRUE(s.ok());
  std::atomic<bool> reading{false};
  Received first;
  std::thread t([&] { first = Read(s->session_id(), 1u << 30, [&](size_t) { reading = true; }); });
  ASSERT_TRUE(Eventually([&] { return reading.load(); }));
  Received second = Read(s->session_id(), 50);
  t.join();
  EXPECT_EQ(first.status.code(), absl::StatusCode::kAborted) << first.status;
  ASSERT_GE(second.seq.size(), 50u);
  EXPECT_EQ(second.header.session_id(), s->session_id());
  for (size_t i = 1; i < second.seq.size(); ++i) ASSERT_EQ(second.seq[i], second.seq[i - 1] + 1);
  EXPECT_GT(second.seq.front(), first.seq.back()) << "the new stream goes on where the old one was";
  (void)client_->CloseSession(s->session_id());
}

TEST_F(E2eTest, AdminReloadMidStreamKeepsSequenceNumbersGapless) {
  v1::CreateSessionRequest req = Unpaced();
  req.set_clip_frames(10);
  absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(req);
  ASSERT_TRUE(s.ok());
  bool reloaded = false;
  // Unpaced frames run ahead of the reader by what the transport buffers, so
  // read until 50 frames of the new version arrived (bounded).
  Received r;
  size_t first_v2 = 0;
  r.status = client_->Subscribe(s->session_id(), nullptr, [&](const v1::FrameChunk& ch) {
    for (int i = 0; i < ch.time_codes_size(); ++i) {
      r.seq.push_back(ch.first_sequence() + i);
      r.version.push_back(ch.model_version());
      if (ch.model_version() == 2 && first_v2 == 0) first_v2 = r.seq.size();
    }
    if (!reloaded && r.seq.size() >= 100) {
      reloaded = true;
      EXPECT_TRUE(
          PublishVersion(dir_.path(), "face", 2, testing_util::MakeTestModel(5, true)).ok());
      absl::StatusOr<v1::ReloadResponse> rr = client_->Reload("face");
      EXPECT_TRUE(rr.ok()) << rr.status();
      if (rr.ok()) {
        EXPECT_EQ(rr->results(0).outcome(), "loaded");
        EXPECT_EQ(rr->results(0).version(), 2);
      }
    }
    return r.seq.size() < 200000 && (first_v2 == 0 || r.seq.size() < first_v2 + 50);
  });
  ASSERT_TRUE(reloaded);
  ASSERT_GT(first_v2, 0u) << "no frame of the new version within 200000 frames";
  for (size_t i = 1; i < r.seq.size(); ++i)
    ASSERT_EQ(r.seq[i], r.seq[i - 1] + 1) << "gap at frame " << i;
  EXPECT_EQ(r.version.front(), 1);
  EXPECT_EQ(r.version.back(), 2);
  // The switch happened at a token boundary (a multiple of clip_frames).
  for (size_t i = 1; i < r.version.size(); ++i) {
    if (r.version[i] != r.version[i - 1]) {
      EXPECT_EQ(r.seq[i] % 10, 0u);
    }
  }
  EXPECT_EQ(client_->Reload("nope").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(E2eTest, ShutdownEndsStreamsWithUnavailable) {
  absl::StatusOr<v1::CreateSessionResponse> s = client_->CreateSession(Unpaced());
  ASSERT_TRUE(s.ok());
  std::atomic<bool> reading{false};
  Received r;
  std::thread reader([&] { r = Read(s->session_id(), 1u << 30, [&](size_t) { reading = true; }); });
  ASSERT_TRUE(Eventually([&] { return reading.load(); }));
  // Draining: health NOT_SERVING and new sessions refused at once, while the
  // running stream goes on; then it ends with UNAVAILABLE.
  std::thread drain([&] { server_->Shutdown(absl::Milliseconds(600)); });
  auto health = grpc::health::v1::Health::NewStub(channel_);
  ASSERT_TRUE(Eventually([&] {
    grpc::ClientContext ctx;
    grpc::health::v1::HealthCheckRequest req;
    grpc::health::v1::HealthCheckResponse resp;
    return health->Check(&ctx, req, &resp).ok() &&
           resp.status() == grpc::health::v1::HealthCheckResponse::NOT_SERVING;
  }));
  EXPECT_EQ(client_->CreateSession(Unpaced()).status().code(), absl::StatusCode::kUnavailable);
  drain.join();
  reader.join();
  EXPECT_EQ(r.status.code(), absl::StatusCode::kUnavailable) << r.status;
}

TEST_F(E2eTest, AutoregressiveModeStreamsPriorTokens) {
  absl::StatusOr<v1::CreateSessionResponse> s =
      client_->CreateSession(Unpaced(v1::MODE_AUTO_AUTOREGRESSIVE));
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->header().mode(), v1::MODE_AUTO_AUTOREGRESSIVE);
  Received r = Read(s->session_id(), 200);
  ASSERT_GE(r.token.size(), 200u);
  // The prior's segments last 10, 20 or 30 frames (test model durations).
  std::set<int> runs;
  int run = 1;
  for (size_t i = 1; i < r.token.size(); ++i) {
    if (r.token[i] == r.token[i - 1]) {
      ++run;
    } else {
      runs.insert(run);
      run = 1;
    }
  }
  for (int len : runs) EXPECT_TRUE(len % 10 == 0) << len;
}

// A model's measured default token source (undriven-train mode) is what a
// session gets when it leaves mode and draw unspecified; GetModelInfo says
// it; asking for data-frequency tokens of a model without them is refused.
// A test model whose prior also knows the data's token frequencies.
Checkpoint WithFrequencies(Checkpoint c) {
  Rng rng(4);
  TokenPrior prior(8, 2, 8, &rng);
  prior.durations() = {10, 20, 30};
  prior.unigram() = {0.3, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1};
  prior.SaveTo(&c);
  return c;
}

TEST(DefaultSource, UnspecifiedModeAndDrawFollowTheModelsRecord) {
  testing_util::TempDir dir;
  Checkpoint ar = WithFrequencies(testing_util::MakeTestModel(1, /*with_prior=*/true));
  ar.config[kDefaultSourceKey] = "autoregressive";
  ar.config[kDefaultTopKKey] = "6";
  ar.config[kDefaultTemperatureKey] = "2.5";
  ar.config[kDefaultSegmentsKey] = "clip";
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, ar).ok());
  Checkpoint df = WithFrequencies(testing_util::MakeTestModel(2, true));
  df.config[kDefaultSourceKey] = "data_frequency";
  ASSERT_TRUE(PublishVersion(dir.path(), "df", 1, df).ok());
  ASSERT_TRUE(PublishVersion(dir.path(), "bare", 1, testing_util::MakeTestModel(3, false)).ok());
  ServerOptions o = testing_util::LoopbackServerOptions(dir.path());
  o.models = {"face", "df", "bare"};
  UndrivenServer server(o);
  absl::StatusOr<int> port = server.Start();
  ASSERT_TRUE(port.ok()) << port.status();
  MotionClient client(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials()));
  struct Case {
    std::string model;
    v1::Mode mode;
    v1::TokenDraw draw;
    v1::Mode want_mode;
    v1::TokenDraw want_draw;
  };
  const Case cases[] = {
      {"face", v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, v1::MODE_AUTO_AUTOREGRESSIVE,
       v1::TOKEN_DRAW_UNIFORM},
      {"face", v1::MODE_AUTO_RANDOM, v1::TOKEN_DRAW_UNSPECIFIED, v1::MODE_AUTO_RANDOM,
       v1::TOKEN_DRAW_UNIFORM},
      {"df", v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, v1::MODE_AUTO_RANDOM,
       v1::TOKEN_DRAW_DATA_FREQUENCY},
      {"df", v1::MODE_AUTO_RANDOM, v1::TOKEN_DRAW_UNIFORM, v1::MODE_AUTO_RANDOM,
       v1::TOKEN_DRAW_UNIFORM},
      {"bare", v1::MODE_UNSPECIFIED, v1::TOKEN_DRAW_UNSPECIFIED, v1::MODE_AUTO_RANDOM,
       v1::TOKEN_DRAW_UNIFORM},
  };
  for (const Case& c : cases) {
    v1::CreateSessionRequest req;
    req.set_model(c.model);
    req.set_mode(c.mode);
    req.set_token_draw(c.draw);
    absl::StatusOr<v1::CreateSessionResponse> s = client.CreateSession(req);
    ASSERT_TRUE(s.ok()) << c.model << ": " << s.status();
    EXPECT_EQ(s->header().mode(), c.want_mode) << c.model << " mode " << c.mode;
    EXPECT_EQ(s->header().token_draw(), c.want_draw) << c.model << " draw " << c.draw;
    (void)client.CloseSession(s->session_id());
  }
  v1::CreateSessionRequest req;
  req.set_model("bare");
  req.set_token_draw(v1::TOKEN_DRAW_DATA_FREQUENCY);
  absl::StatusOr<v1::CreateSessionResponse> refused = client.CreateSession(req);
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(refused.status().message().find("no token frequencies"), std::string::npos)
      << refused.status();
  req.set_token_draw(static_cast<v1::TokenDraw>(9));
  EXPECT_EQ(client.CreateSession(req).status().code(), absl::StatusCode::kInvalidArgument);
  // A temperature is 0 (the model's) or in (0, 100]; anything else is named.
  for (double t : {-1.0, 101.0, std::nan("")}) {
    v1::CreateSessionRequest hot;
    hot.set_model("face");
    hot.set_mode(v1::MODE_AUTO_AUTOREGRESSIVE);
    hot.set_temperature(t);
    absl::StatusOr<v1::CreateSessionResponse> s = client.CreateSession(hot);
    EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument) << t;
    EXPECT_NE(s.status().message().find("temperature"), std::string::npos) << s.status();
  }
  v1::CreateSessionRequest warm;
  warm.set_model("face");
  warm.set_mode(v1::MODE_AUTO_AUTOREGRESSIVE);
  warm.set_temperature(3);
  absl::StatusOr<v1::CreateSessionResponse> ok = client.CreateSession(warm);
  EXPECT_TRUE(ok.ok()) << ok.status();
  if (ok.ok()) (void)client.CloseSession(ok->session_id());

  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo("face");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->default_token_source(), "autoregressive");
  EXPECT_TRUE(info->default_token_source_measured());
  EXPECT_EQ(info->default_top_k(), 6);
  EXPECT_EQ(info->default_temperature(), 2.5);
  EXPECT_EQ(info->default_ar_segments(), "clip");
  EXPECT_EQ(std::vector<std::string>(info->token_sources().begin(), info->token_sources().end()),
            (std::vector<std::string>{"uniform", "data_frequency", "autoregressive"}));
  info = client.GetModelInfo("bare");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->default_token_source(), "uniform");
  EXPECT_FALSE(info->default_token_source_measured());
  EXPECT_EQ(info->default_ar_segments(), "data") << "the built-in lengths without a record";
  EXPECT_EQ(info->token_sources_size(), 1);
  server.Shutdown(absl::ZeroDuration());
}

// GetModelInfo names the ranks the server runs each model's step at.
TEST(LowRankStep, ModelInfoNamesTheServersRanks) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
  ASSERT_TRUE(PublishVersion(dir.path(), "bare", 1, testing_util::MakeTestModel(1, true)).ok());
  ServerOptions o = testing_util::LoopbackServerOptions(dir.path());
  o.models = {"face", "bare"};
  o.low_rank["face"] = {.window = 6};
  UndrivenServer server(o);
  absl::StatusOr<int> port = server.Start();
  ASSERT_TRUE(port.ok()) << port.status();
  MotionClient client(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials()));
  absl::StatusOr<v1::ModelInfo> low = client.GetModelInfo("face"),
                                exact = client.GetModelInfo("bare");
  ASSERT_TRUE(low.ok() && exact.ok());
  EXPECT_EQ(low->window_rank(), 6);
  EXPECT_EQ(low->hidden_rank(), 0);
  EXPECT_EQ(exact->window_rank(), 0);
  // The test model: 16 window inputs + 2 noise, 16 hidden units, 4 outputs
  // (one hidden layer): exact 18 x 16 + 16 x 4; window rank 6: 16 x 6 + 8 x 16 + 16 x 4.
  EXPECT_EQ(exact->step_macs_per_frame(), 18 * 16 + 16 * 4);
  EXPECT_EQ(low->step_macs_per_frame(), 16 * 6 + 8 * 16 + 16 * 4);
  EXPECT_EQ(exact->step_precision(), "fp32");
  server.Shutdown(absl::ZeroDuration());
}

// --weights=int16 shows in GetModelInfo (where the CPU runs it) and streams.
TEST(Int16Step, ModelInfoNamesThePrecisionAndFramesStream) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
  ServerOptions o = testing_util::LoopbackServerOptions(dir.path());
  o.models = {"face"};
  o.weights = PackedMlp::Precision::kInt16;
  UndrivenServer server(o);
  absl::StatusOr<int> port = server.Start();
  ASSERT_TRUE(port.ok()) << port.status();
  MotionClient client(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials()));
  absl::StatusOr<v1::ModelInfo> info = client.GetModelInfo("face");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->step_precision(), PackedMlp::CpuHasAvx2() ? "int16" : "fp32");
  v1::CreateSessionRequest req;
  req.set_mode(v1::MODE_AUTO_RANDOM);
  req.set_unpaced(true);
  req.set_seed(3);
  absl::StatusOr<v1::CreateSessionResponse> session = client.CreateSession(req);
  ASSERT_TRUE(session.ok()) << session.status();
  std::vector<float> values;
  size_t frames = 0;
  const absl::Status read = client.Subscribe(
      session->session_id(), [](const v1::StreamHeader&) {},
      [&](const v1::FrameChunk& ch) {
        values.insert(values.end(), ch.values().begin(), ch.values().end());
        frames += ch.time_codes_size();
        return frames < 20;
      });
  ASSERT_GE(frames, 20u) << read;
  ASSERT_EQ(values.size(), frames * static_cast<size_t>(info->dim()));
  double moved = 0;
  for (size_t i = info->dim(); i < values.size(); ++i) {
    EXPECT_TRUE(std::isfinite(values[i]));
    moved += std::abs(values[i] - values[i - info->dim()]);
  }
  EXPECT_GT(moved, 0) << "the int16 step moves the character";
  server.Shutdown(absl::ZeroDuration());
}

// A recorded default the model cannot serve is a load error naming the key.
TEST(DefaultSource, ARecordWithoutAPriorIsALoadError) {
  Checkpoint c = testing_util::MakeTestModel(1, /*with_prior=*/false);
  c.config[kDefaultSourceKey] = "autoregressive";
  absl::StatusOr<std::shared_ptr<const MotionModel>> m = LoadMotionModel(c);
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find(kDefaultSourceKey), std::string::npos) << m.status();
  c.config[kDefaultSourceKey] = "best";
  m = LoadMotionModel(c);
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("unknown token source 'best'"), std::string::npos)
      << m.status();
}

// The token catalogue of the shipped face: one entry per token with its
// decoded frame, frequency and strongest blendshapes; the decoded frames sent
// back through EncodeFrames come back as their own tokens; bad frames are
// refused with the reason.
TEST(ShippedModel, TokenCatalogueAndEncodeFramesRoundTrip) {
  const std::string root = UNDRIVEN_MODELS_DIR;
  if (ListVersions(root, "face").empty()) GTEST_SKIP() << "no shipped face model under " << root;
  UndrivenServer server(testing_util::LoopbackServerOptions(root));
  absl::StatusOr<int> port = server.Start();
  ASSERT_TRUE(port.ok()) << port.status();
  MotionClient client(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials()));
  absl::StatusOr<v1::TokenCatalogue> c = client.GetTokenCatalogue("face", 4);
  ASSERT_TRUE(c.ok()) << c.status();
  ASSERT_EQ(c->tokens_size(), 64);
  const int dim = c->feature_names_size();
  double total = 0;
  std::vector<float> frames;
  for (int k = 0; k < 64; ++k) {
    const v1::TokenEntry& t = c->tokens(k);
    EXPECT_EQ(t.token(), k);
    ASSERT_EQ(t.frame_size(), dim);
    EXPECT_EQ(t.top_names_size(), 4);
    for (int j = 1; j < t.top_values_size(); ++j) EXPECT_GE(t.top_values(j - 1), t.top_values(j));
    EXPECT_NE(t.summary().find(t.top_names(0)), std::string::npos) << t.summary();
    total += t.frequency();
    frames.insert(frames.end(), t.frame().begin(), t.frame().end());
  }
  EXPECT_NEAR(total, 1.0, 1e-3) << "frequencies are shares of the training frames";
  absl::StatusOr<std::vector<int>> back = client.EncodeFrames("face", frames);
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_EQ(back->size(), 64u);
  int same = 0;
  for (int k = 0; k < 64; ++k) same += (*back)[k] == k;
  EXPECT_GE(same, 58) << "decoded token frames should encode back to their tokens";

  std::vector<float> ragged(frames.begin(), frames.begin() + dim + 1);
  absl::StatusOr<std::vector<int>> bad = client.EncodeFrames("face", ragged);
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("frames x 61"), std::string::npos) << bad.status();
  std::vector<float> nan(frames.begin(), frames.begin() + dim);
  nan[17] = std::nanf("");
  bad = client.EncodeFrames("face", nan);
  EXPECT_NE(bad.status().message().find("channel JawOpen: not a finite number"), std::string::npos)
      << bad.status();
  EXPECT_EQ(client.GetTokenCatalogue("nope").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(client.GetTokenCatalogue("face", 99).status().code(),
            absl::StatusCode::kInvalidArgument);
  server.Shutdown(absl::Seconds(1));
}

// The shipped face model, served: frames made from pushed tokens encode back
// to those tokens far above chance (the quality report's hit rate, end to end).
// undriven-eval measures Hit 0.24 for face/1 under uniform random tokens
// (RESULTS §6.4); 1,200 frames of 20-frame segments keep the sample's noise
// well inside the 6x-chance bar (600 frames gave 0.13-0.15 across machines).
TEST(ShippedModel, PushedTokensAreHitAboveChance) {
  const std::string root = UNDRIVEN_MODELS_DIR;
  if (ListVersions(root, "face").empty()) GTEST_SKIP() << "no shipped face model under " << root;
  UndrivenServer server(testing_util::LoopbackServerOptions(root));
  absl::StatusOr<int> port = server.Start();
  ASSERT_TRUE(port.ok()) << port.status();
  MotionClient client(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials()));
  v1::CreateSessionRequest req;
  req.set_mode(v1::MODE_TOKENS);
  req.set_unpaced(true);
  req.set_seed(11);
  absl::StatusOr<v1::CreateSessionResponse> s = client.CreateSession(req);
  ASSERT_TRUE(s.ok()) << s.status();
  std::vector<std::pair<int, int>> segs;
  for (int i = 0; i < 60; ++i) segs.emplace_back((i * 17) % 64, 20);
  ASSERT_TRUE(client.PushTokens(s->session_id(), segs, false).ok());
  const int dim = s->header().dim();
  std::vector<float> values;
  std::vector<int> tokens;
  (void)client.Subscribe(s->session_id(), nullptr, [&](const v1::FrameChunk& ch) {
    values.insert(values.end(), ch.values().begin(), ch.values().end());
    tokens.insert(tokens.end(), ch.tokens().begin(), ch.tokens().end());
    return tokens.size() < 1200;
  });
  absl::StatusOr<LoadedCheckpoint> ck = ReadLatestVersion(root, "face");
  ASSERT_TRUE(ck.ok());
  absl::StatusOr<VqVae> vq = VqVae::FromCheckpoint(ck->checkpoint);
  ASSERT_TRUE(vq.ok());
  Eigen::MatrixXf frames = Eigen::Map<Eigen::MatrixXf>(values.data(), dim, tokens.size());
  ck->checkpoint.norm.Normalize(&frames);
  std::vector<int> back = vq->Tokenize(frames);
  double hits = 0;
  for (size_t i = 0; i < back.size(); ++i) hits += back[i] == tokens[i];
  const double hit = hits / back.size();
  EXPECT_GT(hit, 6.0 / 64) << "hit rate " << hit << " vs chance 1/64";
  server.Shutdown(absl::Seconds(1));
}

// A model with nothing to serve is an error at start-up naming the folder,
// unless the server is told to wait for it; then health turns SERVING as soon
// as a version is loaded (the model manager's swap listener, no polling).
TEST(ServerStartup, AModelWithoutVersionsFailsStartNamingTheFolder) {
  testing_util::TempDir dir;
  ServerOptions o = testing_util::LoopbackServerOptions(dir.path());
  UndrivenServer server(o);
  absl::StatusOr<int> port = server.Start();
  EXPECT_EQ(port.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(port.status().message().find(dir.path() + "/face"), std::string::npos) << port.status();
  EXPECT_NE(port.status().message().find("--wait_for_models"), std::string::npos) << port.status();
  // A corrupt only version is named as such.
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  testing_util::WriteText(VersionPath(dir.path(), "face", 1) + "/model.ckpt", "garbage");
  UndrivenServer again(o);
  port = again.Start();
  EXPECT_EQ(port.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(port.status().message().find("failed to load"), std::string::npos) << port.status();
}

TEST(ServerStartup, WaitingForAModelServesOnceAVersionAppears) {
  testing_util::TempDir dir;
  ServerOptions o = testing_util::LoopbackServerOptions(dir.path());
  o.wait_for_models = true;
  UndrivenServer server(o);
  absl::StatusOr<int> port = server.Start();
  ASSERT_TRUE(port.ok()) << port.status();
  auto channel =
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials());
  auto admin = grpc::CreateChannel(absl::StrCat("127.0.0.1:", server.admin_port()),
                                   grpc::InsecureChannelCredentials());
  auto health = grpc::health::v1::Health::NewStub(channel);
  auto status = [&] {
    grpc::ClientContext ctx;
    grpc::health::v1::HealthCheckRequest req;
    grpc::health::v1::HealthCheckResponse resp;
    EXPECT_TRUE(health->Check(&ctx, req, &resp).ok());
    return resp.status();
  };
  EXPECT_EQ(status(), grpc::health::v1::HealthCheckResponse::NOT_SERVING);
  MotionClient client(channel, {.admin_channel = admin});
  EXPECT_EQ(client.CreateSession({}).status().code(), absl::StatusCode::kUnavailable);
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  absl::StatusOr<v1::ReloadResponse> r = client.Reload("face");
  ASSERT_TRUE(r.ok()) << r.status();
  ASSERT_EQ(r->results_size(), 1);
  EXPECT_EQ(r->results(0).outcome(), "loaded");
  EXPECT_EQ(status(), grpc::health::v1::HealthCheckResponse::SERVING)
      << "health follows the swap at once";
  EXPECT_TRUE(client.CreateSession({}).ok());
  server.Shutdown(absl::Seconds(1));
}

}  // namespace
}  // namespace undriven
