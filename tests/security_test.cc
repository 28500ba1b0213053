// Each attack that worked on the open service, re-run against the fixes:
// hijacking another key's session, predicting ids, calling admin methods
// without an admin key, holding a slot with a reader that never reads,
// flooding from one key, NaN and out-of-range numbers, huge pushes, and
// plaintext or certificate-less clients against TLS / mTLS.
#include <sys/wait.h>

#include <bitset>
#include <cmath>
#include <limits>
#include <set>
#include <thread>

#include "absl/synchronization/notification.h"
#include "client/client.h"
#include "engine/checkpoint/model_dir.h"
#include "grpcpp/generic/generic_stub.h"
#include "gtest/gtest.h"
#include "proto/grpc/health/v1/health.grpc.pb.h"
#include "server/auth.h"
#include "server/server.h"
#include "test_model.h"
#include "test_server.h"
#include "test_util.h"

namespace undriven {
namespace {

constexpr char kAliceSecret[] = "alice-secret-0123456789";
constexpr char kBobSecret[] = "bob-secret-abcdefghijkl";
constexpr char kAdminSecret[] = "admin-secret-zyxwvutsrq";

class SecureServer : public ::testing::Test {
 protected:
  void Start(ServerOptions o) {
    ASSERT_TRUE(PublishVersion(dir_.path(), "face", 1, testing_util::MakeTestModel(1, true)).ok());
    testing_util::WriteText(dir_.File("keys"), std::string("# keys\nalice:") + kAliceSecret +
                                                   "\nbob:" + kBobSecret + "\nops:" + kAdminSecret +
                                                   ":admin\n");
    const ServerOptions base = testing_util::LoopbackServerOptions(dir_.path());
    o.model_root = base.model_root;
    o.models = base.models;
    o.address = base.address;
    o.admin_address = base.admin_address;
    o.poll_period = base.poll_period;
    if (o.api_keys_file.empty()) o.api_keys_file = dir_.File("keys");
    server_ = std::make_unique<UndrivenServer>(o);
    absl::StatusOr<int> port = server_->Start();
    ASSERT_TRUE(port.ok()) << port.status();
    port_ = *port;
  }
  void TearDown() override {
    if (server_) server_->Shutdown(absl::ZeroDuration());
  }
  std::unique_ptr<MotionClient> Client(const std::string& key) {
    auto ch =
        grpc::CreateChannel(absl::StrCat("127.0.0.1:", port_), grpc::InsecureChannelCredentials());
    ClientOptions o;
    o.api_key = key;
    return std::make_unique<MotionClient>(ch, o);
  }
  static v1::CreateSessionRequest Tokens() {
    v1::CreateSessionRequest r;
    r.set_mode(v1::MODE_TOKENS);
    r.set_unpaced(true);
    return r;
  }

  testing_util::TempDir dir_;
  std::unique_ptr<UndrivenServer> server_;
  int port_ = 0;
};

TEST_F(SecureServer, AnotherKeysSessionIsNotFoundLikeAnUnknownOne) {
  Start({});
  auto alice = Client(kAliceSecret), bob = Client(kBobSecret);
  absl::StatusOr<v1::CreateSessionResponse> s = alice->CreateSession(Tokens());
  ASSERT_TRUE(s.ok()) << s.status();
  const std::string id = s->session_id();
  const std::string unknown(id.size(), 'f');
  for (const std::string& target : {id, unknown}) {
    absl::Status sub = bob->Subscribe(target, nullptr, [](const v1::FrameChunk&) { return true; });
    EXPECT_EQ(sub.code(), absl::StatusCode::kNotFound) << sub;
    EXPECT_EQ(bob->PushTokens(target, {{1, 5}}, false).status().code(),
              absl::StatusCode::kNotFound);
    EXPECT_EQ(bob->CloseSession(target).status().code(), absl::StatusCode::kNotFound);
  }
  // The two answers cannot be told apart but by the id they quote.
  absl::Status a = bob->CloseSession(id).status(), b = bob->CloseSession(unknown).status();
  EXPECT_EQ(std::string(a.message()).substr(0, 11), std::string(b.message()).substr(0, 11));
  // The owner's session was untouched.
  EXPECT_TRUE(alice->PushTokens(id, {{1, 5}}, false).ok());
  int frames = 0;
  EXPECT_EQ(alice
                ->Subscribe(id, nullptr,
                            [&](const v1::FrameChunk& ch) {
                              frames += ch.time_codes_size();
                              return frames < 10;
                            })
                .code(),
            absl::StatusCode::kCancelled);
  EXPECT_GE(frames, 10);
  EXPECT_TRUE(alice->CloseSession(id).ok());
}

TEST_F(SecureServer, CallsWithoutAValidKeyAreUnauthenticated) {
  Start({});
  for (const std::string& key : {std::string(), std::string("not-a-key-at-all-xx")}) {
    auto c = Client(key);
    EXPECT_EQ(c->CreateSession(Tokens()).status().code(), absl::StatusCode::kUnauthenticated);
    EXPECT_EQ(c->GetModelInfo("").status().code(), absl::StatusCode::kUnauthenticated);
    EXPECT_EQ(c->PushTokens("x", {{1, 1}}, false).status().code(),
              absl::StatusCode::kUnauthenticated);
    EXPECT_EQ(c->CloseSession("x").status().code(), absl::StatusCode::kUnauthenticated);
    EXPECT_EQ(c->Subscribe("x", nullptr, [](const v1::FrameChunk&) { return true; }).code(),
              absl::StatusCode::kUnauthenticated);
    std::unique_ptr<MotionClient::Drive> d = c->StartDrive(Tokens());
    EXPECT_EQ(d->Finish().code(), absl::StatusCode::kUnauthenticated);
  }
  EXPECT_TRUE(Client(kBobSecret)->GetModelInfo("").ok());
}

TEST_F(SecureServer, ReloadNeedsAnAdminKey) {
  Start({});
  EXPECT_EQ(Client(kAliceSecret)->Reload("").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(Client("")->Reload("").status().code(), absl::StatusCode::kUnauthenticated);
  absl::StatusOr<v1::ReloadResponse> r = Client(kAdminSecret)->Reload("");
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->results(0).outcome(), "unchanged");
  // With keys on, the admin port wants an admin key too.
  auto admin = grpc::CreateChannel(absl::StrCat("127.0.0.1:", server_->admin_port()),
                                   grpc::InsecureChannelCredentials());
  ClientOptions o;
  o.admin_channel = admin;
  o.api_key = kBobSecret;
  EXPECT_EQ(MotionClient(admin, o).Reload("").status().code(), absl::StatusCode::kPermissionDenied);
}

TEST(OpenServer, ReloadOnlyOnTheAdminPortWithoutKeys) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  UndrivenServer server(testing_util::LoopbackServerOptions(dir.path()));
  absl::StatusOr<int> port = server.Start();
  ASSERT_TRUE(port.ok());
  auto main =
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", *port), grpc::InsecureChannelCredentials());
  auto admin = grpc::CreateChannel(absl::StrCat("127.0.0.1:", server.admin_port()),
                                   grpc::InsecureChannelCredentials());
  EXPECT_EQ(MotionClient(main).Reload("").status().code(), absl::StatusCode::kPermissionDenied);
  ClientOptions co;
  co.admin_channel = admin;
  EXPECT_TRUE(MotionClient(main, co).Reload("").ok());
  server.Shutdown(absl::ZeroDuration());
}

// One ServerReflectionInfo exchange (a list_services request) over a
// generic stub: whether the server answered, and the call's status.
std::pair<bool, grpc::Status> AskReflection(int port) {
  auto ch =
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", port), grpc::InsecureChannelCredentials());
  grpc::GenericStub stub(ch);
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  grpc::CompletionQueue cq;
  std::unique_ptr<grpc::GenericClientAsyncReaderWriter> call =
      stub.PrepareCall(&ctx, "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo", &cq);
  void* tag;
  bool ok;
  auto step = [&](intptr_t want) {
    EXPECT_TRUE(cq.Next(&tag, &ok));
    EXPECT_EQ(reinterpret_cast<intptr_t>(tag), want);
    return ok;
  };
  call->StartCall(reinterpret_cast<void*>(1));
  step(1);
  const std::string request("\x3a\x00", 2);  // field 7 (list_services) = ""
  grpc::Slice slice(request);
  grpc::ByteBuffer out(&slice, 1);
  call->Write(out, reinterpret_cast<void*>(2));
  step(2);
  call->WritesDone(reinterpret_cast<void*>(3));
  step(3);
  grpc::ByteBuffer in;
  call->Read(&in, reinterpret_cast<void*>(4));
  const bool answered = step(4);
  if (answered) {  // the stream ends after our half-close
    call->Read(&in, reinterpret_cast<void*>(5));
    step(5);
  }
  grpc::Status status;
  call->Finish(&status, reinterpret_cast<void*>(6));
  step(6);
  return {answered, status};
}

// Reflection is served only with --reflection, and then on the main port
// only (linking gRPC's reflection library turned it on everywhere).
TEST(OpenServer, ReflectionOnlyWhenAskedForAndNotOnTheAdminPort) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  {
    UndrivenServer server(testing_util::LoopbackServerOptions(dir.path()));
    absl::StatusOr<int> port = server.Start();
    ASSERT_TRUE(port.ok()) << port.status();
    for (int p : {*port, server.admin_port()}) {
      auto [answered, status] = AskReflection(p);
      EXPECT_FALSE(answered) << p;
      EXPECT_EQ(status.error_code(), grpc::StatusCode::UNIMPLEMENTED) << p;
    }
    server.Shutdown(absl::ZeroDuration());
  }
  ServerOptions o = testing_util::LoopbackServerOptions(dir.path());
  o.reflection = true;
  UndrivenServer server(o);
  absl::StatusOr<int> port = server.Start();
  ASSERT_TRUE(port.ok()) << port.status();
  auto [answered, status] = AskReflection(*port);
  EXPECT_TRUE(answered);
  EXPECT_TRUE(status.ok()) << status.error_message();
  auto [admin_answered, admin_status] = AskReflection(server.admin_port());
  EXPECT_FALSE(admin_answered);
  EXPECT_EQ(admin_status.error_code(), grpc::StatusCode::UNIMPLEMENTED);
  server.Shutdown(absl::ZeroDuration());
}

// The admin port serves Reload without a key: it must not leave loopback
// without keys.
TEST(OpenServer, ANonLoopbackAdminAddressNeedsKeys) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  ServerOptions o = testing_util::LoopbackServerOptions(dir.path());
  o.admin_address = "0.0.0.0:0";
  UndrivenServer server(o);
  absl::StatusOr<int> port = server.Start();
  ASSERT_FALSE(port.ok());
  EXPECT_NE(port.status().message().find("the admin address 0.0.0.0:0 is not loopback"),
            std::string::npos)
      << port.status();
}

TEST(SessionIds, Are128RandomBitsWithNothingSharedBetweenThem) {
  testing_util::TempDir dir;
  ASSERT_TRUE(PublishVersion(dir.path(), "face", 1, testing_util::MakeTestModel(1)).ok());
  ModelManager models(ModelManagerOptions{dir.path(), {"face"}}, nullptr);
  models.LoadNow();
  RealClock clock;
  EngineOptions eo;
  eo.max_sessions = 5000;
  MotionEngine engine(&models, &clock, nullptr, eo);
  std::set<std::string> ids;
  std::vector<int> ones(128, 0);
  std::string prev;
  double shared_prefix = 0;
  const int n = 2000;
  for (int i = 0; i < n; ++i) {
    absl::StatusOr<std::shared_ptr<Session>> s = engine.CreateSession({});
    ASSERT_TRUE(s.ok()) << s.status();
    const std::string id = (*s)->id();
    ASSERT_EQ(id.size(), 32u) << id;
    ASSERT_EQ(id.find_first_not_of("0123456789abcdef"), std::string::npos) << id;
    ASSERT_TRUE(ids.insert(id).second) << "repeated id " << id;
    for (int b = 0; b < 128; ++b) {
      const int nibble = std::stoi(id.substr(b / 4, 1), nullptr, 16);
      ones[b] += (nibble >> (3 - b % 4)) & 1;
    }
    size_t k = 0;
    while (!prev.empty() && k < id.size() && id[k] == prev[k]) ++k;
    shared_prefix += static_cast<double>(k);
    prev = id;
  }
  // Every bit is a fair coin (n = 2000: sd 22; 6 sd either side), and
  // consecutive ids share a prefix of 1/15 hex digits on average: no counter.
  for (int b = 0; b < 128; ++b) EXPECT_NEAR(ones[b], n / 2, 6 * std::sqrt(n / 4.0)) << "bit " << b;
  EXPECT_LT(shared_prefix / (n - 1), 0.2);
}

TEST_F(SecureServer, AReaderThatNeverReadsLosesItsSlot) {
  ServerOptions o;
  // 1 s before a full outbox counts as a stalled reader: time for even a
  // sanitizer build's writer to fill the client's window first (at 300 ms
  // TSan's slowdown sometimes closed the session while the window still had
  // room, and the rest was delivered without the final-write timeout).
  o.engine.slow_client_timeout = absl::Seconds(1);
  o.engine.outbox_frames = 8;
  o.service.final_write_timeout = absl::Milliseconds(300);
  Start(o);
  auto alice = Client(kAliceSecret);
  v1::CreateSessionRequest req;
  req.set_unpaced(true);
  absl::StatusOr<v1::CreateSessionResponse> s = alice->CreateSession(req);
  ASSERT_TRUE(s.ok());
  // Subscribe by hand and never call Read: transport and outbox fill up.
  // A small, fixed receive window: the server's writes block as soon as it
  // is full, however fast or slow this build runs.
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_HTTP2_BDP_PROBE, 0);
  args.SetInt(GRPC_ARG_HTTP2_STREAM_LOOKAHEAD_BYTES, 4096);
  auto stub = v1::MotionService::NewStub(grpc::CreateCustomChannel(
      absl::StrCat("127.0.0.1:", port_), grpc::InsecureChannelCredentials(), args));
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", std::string("Bearer ") + kAliceSecret);
  v1::SubscribeRequest sub;
  sub.set_session_id(s->session_id());
  std::unique_ptr<grpc::ClientReader<v1::FrameStreamMessage>> reader = stub->Subscribe(&ctx, sub);
  bool gone = false;
  for (int i = 0; i < 200 && !gone; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    gone = server_->engine().num_sessions() == 0;
  }
  EXPECT_TRUE(gone) << "the stalled unpaced session still holds its slot";
  // Nor does its call stay open: the rest of the stream cannot be delivered
  // (the client reads nothing and its window is full), so after the
  // final-write timeout the server cancels it and the call ends.
  bool closed = false;
  for (int i = 0; i < 200 && !closed; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    closed = server_->metrics().streams_open().Value() == 0.0;
  }
  EXPECT_TRUE(closed) << "the closed session's call is still open";
  EXPECT_EQ(server_->metrics().Rejected("final_write_timeout").Value(), 1.0)
      << "the call ended without the final-write timeout: the client window was not full";
  ctx.TryCancel();
}

TEST_F(SecureServer, OneKeyCannotTakeEverySlot) {
  ServerOptions o;
  o.service.max_sessions_per_key = 3;
  Start(o);
  auto alice = Client(kAliceSecret), bob = Client(kBobSecret);
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(alice->CreateSession(Tokens()).ok());
  absl::StatusOr<v1::CreateSessionResponse> extra = alice->CreateSession(Tokens());
  EXPECT_EQ(extra.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(extra.status().message().find("alice"), std::string::npos) << extra.status();
  EXPECT_TRUE(bob->CreateSession(Tokens()).ok()) << "another key is not locked out";
}

// One key's crowds cannot take every crowd character from the others (one
// key took all 65,536 before).
TEST_F(SecureServer, OneKeyCannotTakeEveryCrowdCharacter) {
  ServerOptions o;
  o.engine.max_crowd_characters = 100;
  o.service.limits.max_crowd_characters = 100;
  o.service.max_crowd_characters_per_key = 40;
  Start(o);
  auto alice = Client(kAliceSecret), bob = Client(kBobSecret);
  v1::CreateCrowdRequest req;
  req.set_count(30);
  absl::StatusOr<v1::CreateCrowdResponse> first = alice->CreateCrowd(req);
  ASSERT_TRUE(first.ok()) << first.status();
  absl::StatusOr<v1::CreateCrowdResponse> second = alice->CreateCrowd(req);  // 60 > 40
  EXPECT_EQ(second.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(second.status().message().find("key 'alice' animates 30 crowd characters"),
            std::string::npos)
      << second.status();
  req.set_count(40);
  EXPECT_TRUE(bob->CreateCrowd(req).ok()) << "another key is not locked out";
  // Closing a crowd gives its characters back.
  ASSERT_TRUE(alice->CloseCrowd(first->crowd_id()).ok());
  EXPECT_TRUE(alice->CreateCrowd(req).ok());
}

TEST_F(SecureServer, CreateSessionIsRateLimitedPerKey) {
  ServerOptions o;
  o.service.create_rate_per_key = 2;  // bursts of 4
  Start(o);
  auto alice = Client(kAliceSecret), bob = Client(kBobSecret);
  int ok = 0, limited = 0;
  const absl::Time t0 = absl::Now();
  for (int i = 0; i < 12; ++i) {
    absl::StatusOr<v1::CreateSessionResponse> s = alice->CreateSession(Tokens());
    if (s.ok()) {
      ++ok;
      (void)alice->CloseSession(s->session_id());
    } else if (s.status().code() == absl::StatusCode::kResourceExhausted) {
      ++limited;
    }
  }
  // A burst of 4 plus what 2/s refills while the loop ran (longer under a
  // sanitizer), rounded up.
  const int refilled = static_cast<int>(std::ceil(2 * absl::ToDoubleSeconds(absl::Now() - t0)));
  EXPECT_LE(ok, 4 + refilled) << "a burst of 4 plus what 2/s refills during the loop";
  EXPECT_GE(limited, 12 - 4 - refilled);
  EXPECT_GE(limited, 1);
  EXPECT_TRUE(bob->CreateSession(Tokens()).ok());
}

TEST_F(SecureServer, BadNumbersAndHugeRequestsAreRefusedBeforeUse) {
  Start({});
  auto alice = Client(kAliceSecret);
  v1::CreateSessionRequest nan = Tokens();
  nan.set_fps(std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(alice->CreateSession(nan).status().code(), absl::StatusCode::kInvalidArgument);
  v1::CreateSessionRequest seq = Tokens();
  seq.set_first_sequence(uint64_t{1} << 60);
  EXPECT_EQ(alice->CreateSession(seq).status().code(), absl::StatusCode::kInvalidArgument);
  v1::CreateSessionRequest frames = Tokens();
  for (int i = 0; i < 4 * 5; ++i) frames.add_initial_frames(0.3f);  // 5 frames, window 4
  absl::StatusOr<v1::CreateSessionResponse> f = alice->CreateSession(frames);
  EXPECT_EQ(f.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(f.status().message().find("window"), std::string::npos) << f.status();

  absl::StatusOr<v1::CreateSessionResponse> s = alice->CreateSession(Tokens());
  ASSERT_TRUE(s.ok());
  std::vector<std::pair<int, int>> many(100000, {1, 1});
  EXPECT_EQ(alice->PushTokens(s->session_id(), many, false).status().code(),
            absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(alice->PushTokens(s->session_id(), {{1, 2000000000}}, false).status().code(),
            absl::StatusCode::kResourceExhausted);
  EXPECT_TRUE(alice->PushTokens(s->session_id(), {{1, 5}}, false).ok())
      << "the session still works";
  // A 1 kB id is not echoed back; a 10 kB one is over the 4 KiB a small
  // request may have, refused before it is parsed.
  absl::Status st = alice->CloseSession(std::string(1000, 'x')).status();
  EXPECT_EQ(st.code(), absl::StatusCode::kNotFound);
  EXPECT_LT(st.message().size(), 100u) << st.message();
  st = alice->CloseSession(std::string(10000, 'x')).status();
  EXPECT_EQ(st.code(), absl::StatusCode::kResourceExhausted) << st;
  EXPECT_LT(st.message().size(), 100u) << st.message();
  // Auto sessions say they take no tokens.
  absl::StatusOr<v1::CreateSessionResponse> a = alice->CreateSession({});
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(alice->PushTokens(a->session_id(), {{1, 5}}, false).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

// Plaintext with keys: a large request is not parsed before its key is
// checked, and one over its method's limit is not parsed at all.
TEST_F(SecureServer, KeyAndSizeAreCheckedBeforeARequestIsParsed) {
  Start({});
  std::vector<std::pair<int, int>> huge(600000, {1, 1});  // 3.6 MB: under the transport's 4 MB
  auto nobody = Client("");
  EXPECT_EQ(nobody->PushTokens(std::string(32, 'a'), huge, false).status().code(),
            absl::StatusCode::kUnauthenticated);
  auto wrong = Client("wrong-secret-0123456789");
  EXPECT_EQ(wrong->PushTokens(std::string(32, 'a'), huge, false).status().code(),
            absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(server_->metrics().Rejected("unauthenticated").Value(), 2.0);
  EXPECT_EQ(server_->metrics().Rejected("bad_tokens").Value(), 0.0)
      << "an unauthenticated push was looked at";
  // With a key: refused by its size, before parsing (a parsed one would be
  // refused for its 600,000 segments, by ToSegments).
  auto alice = Client(kAliceSecret);
  absl::StatusOr<v1::CreateSessionResponse> s = alice->CreateSession(Tokens());
  ASSERT_TRUE(s.ok()) << s.status();
  absl::Status st = alice->PushTokens(s->session_id(), huge, false).status();
  EXPECT_EQ(st.code(), absl::StatusCode::kResourceExhausted) << st;
  EXPECT_NE(st.message().find("a PushTokens request of "), std::string::npos) << st;
  EXPECT_NE(st.message().find("bytes; the limit is 65536"), std::string::npos) << st;
  EXPECT_EQ(server_->metrics().Rejected("request_too_large").Value(), 1.0);
  // The largest push the limits allow still fits: 4096 segments of the
  // largest tokens and lengths.
  std::vector<std::pair<int, int>> most(4096, {7, 4});
  absl::StatusOr<int64_t> q = alice->PushTokens(s->session_id(), most, true);
  EXPECT_TRUE(q.ok()) << q.status();
  // A CreateSession over its 1 MiB: refused by size.
  v1::CreateSessionRequest big = Tokens();
  for (int i = 0; i < 300000; ++i) big.add_initial_frames(0.3f);
  absl::Status cs = alice->CreateSession(big).status();
  EXPECT_EQ(cs.code(), absl::StatusCode::kResourceExhausted) << cs;
  EXPECT_NE(cs.message().find("a CreateSession request of "), std::string::npos) << cs;
}

// A caller without a key is answered at call start: before its message is
// read (the transport's 4 MiB limit never sees an 8 MiB push without a key),
// and without waiting for a message it never sends.
TEST_F(SecureServer, AKeylessCallIsAnsweredBeforeItsMessageIsRead) {
  Start({});
  std::vector<std::pair<int, int>> too_big(1400000, {1, 1});  // 8.4 MB: over the transport's 4
  absl::Status st = Client("")->PushTokens(std::string(32, 'a'), too_big, false).status();
  EXPECT_EQ(st.code(), absl::StatusCode::kUnauthenticated) << st;
  auto alice = Client(kAliceSecret);
  st = alice->PushTokens(std::string(32, 'a'), too_big, false).status();
  EXPECT_EQ(st.code(), absl::StatusCode::kResourceExhausted) << st << " (read: too large)";

  // A call that opens and sends nothing: refused at once without a key; with
  // one it waits for its message (and runs out of time).
  grpc::GenericStub stub(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", port_), grpc::InsecureChannelCredentials()));
  auto open_and_wait = [&](const std::string& key,
                           const std::string& method = "/undriven.v1.MotionService/PushTokens") {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(3));
    if (!key.empty()) ctx.AddMetadata("authorization", "Bearer " + key);
    grpc::CompletionQueue cq;
    std::unique_ptr<grpc::GenericClientAsyncReaderWriter> call =
        stub.PrepareCall(&ctx, method, &cq);
    void* tag = nullptr;
    bool ok = false;
    call->StartCall(reinterpret_cast<void*>(1));
    EXPECT_TRUE(cq.Next(&tag, &ok));
    grpc::Status status;
    call->Finish(&status, reinterpret_cast<void*>(2));
    EXPECT_TRUE(cq.Next(&tag, &ok));
    cq.Shutdown();
    while (cq.Next(&tag, &ok)) {
    }
    return status;
  };
  const absl::Time t0 = absl::Now();
  grpc::Status keyless = open_and_wait("");
  EXPECT_EQ(keyless.error_code(), grpc::StatusCode::UNAUTHENTICATED) << keyless.error_message();
  EXPECT_LT(absl::Now() - t0, absl::Seconds(2)) << "a keyless call waited for its message";
  grpc::Status keyed = open_and_wait(kAliceSecret);
  EXPECT_EQ(keyed.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED) << keyed.error_message();
  // So does every method but Drive (whose reactor reads only after the key).
  for (const char* m : {"CreateSession", "Subscribe", "PushAction", "PushChannels", "CloseSession",
                        "GetModelInfo", "GetTokenCatalogue", "EncodeFrames", "CreateCrowd",
                        "SubscribeCrowd", "PushCrowdTokens", "CloseCrowd"}) {
    const absl::Time t = absl::Now();
    grpc::Status refused = open_and_wait("", absl::StrCat("/undriven.v1.MotionService/", m));
    EXPECT_EQ(refused.error_code(), grpc::StatusCode::UNAUTHENTICATED) << m;
    EXPECT_LT(absl::Now() - t, absl::Seconds(2)) << m << " waited for its message";
  }
  // A method the server does not have is still UNIMPLEMENTED.
  grpc::Status unknown = open_and_wait(kAliceSecret, "/undriven.v1.MotionService/NoSuchMethod");
  EXPECT_EQ(unknown.error_code(), grpc::StatusCode::UNIMPLEMENTED) << unknown.error_message();
  // And the server's metrics name why the keyless calls were refused.
  EXPECT_EQ(server_->metrics().Rejected("request_too_large").Value(), 0.0)
      << "the keyed 8 MB push is refused by the transport, not read";
  EXPECT_GE(server_->metrics().Rejected("unauthenticated").Value(), 2.0);
}

// --memory_quota_mb bounds the request bytes being read at once: each call
// takes its method's limit before its message is read (EncodeFrames 4 MiB),
// so with a 5 MiB quota one EncodeFrames waiting for its message leaves no
// room for a second (RESOURCE_EXHAUSTED before it is read), small calls still
// fit, and the room comes back when the first call ends.
TEST_F(SecureServer, TheMemoryQuotaBoundsTheRequestsBeingRead) {
  ServerOptions o;
  o.memory_quota_bytes = 5 << 20;
  Start(o);
  auto alice = Client(kAliceSecret);
  const int dim = alice->GetModelInfo("")->dim();
  const std::vector<float> frame(static_cast<size_t>(dim), 0.1f);
  grpc::GenericStub stub(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", port_), grpc::InsecureChannelCredentials()));
  grpc::ClientContext held;
  held.AddMetadata("authorization", std::string("Bearer ") + kAliceSecret);
  grpc::CompletionQueue cq;
  std::unique_ptr<grpc::GenericClientAsyncReaderWriter> call =
      stub.PrepareCall(&held, "/undriven.v1.MotionService/EncodeFrames", &cq);
  void* tag = nullptr;
  bool ok = false;
  call->StartCall(reinterpret_cast<void*>(1));
  ASSERT_TRUE(cq.Next(&tag, &ok));
  // Once the held call has reached the server, a second EncodeFrames is refused.
  absl::Status second;
  for (int i = 0; i < 100; ++i) {
    second = alice->EncodeFrames("", frame).status();
    if (second.code() == absl::StatusCode::kResourceExhausted) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(second.code(), absl::StatusCode::kResourceExhausted) << second;
  EXPECT_NE(second.message().find("--memory_quota_mb"), std::string::npos) << second;
  EXPECT_GE(server_->metrics().Rejected("memory_quota").Value(), 1.0);
  EXPECT_TRUE(alice->GetModelInfo("").ok()) << "a 4 KiB request still fits";
  held.TryCancel();
  grpc::Status status;
  call->Finish(&status, reinterpret_cast<void*>(2));
  ASSERT_TRUE(cq.Next(&tag, &ok));
  cq.Shutdown();
  while (cq.Next(&tag, &ok)) {
  }
  absl::Status after;
  for (int i = 0; i < 100; ++i) {
    after = alice->EncodeFrames("", frame).status();
    if (after.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(after.ok()) << "the held call's room came back: " << after;
}

TEST_F(SecureServer, KeysFileReloadsAndABadOneKeepsTheOldKeys) {
  Start({});
  const std::string carol = "carol-secret-0123456789";
  EXPECT_EQ(Client(carol)->GetModelInfo("").status().code(), absl::StatusCode::kUnauthenticated);
  testing_util::WriteText(dir_.File("keys"), "carol:" + carol + "\n");
  ASSERT_TRUE(server_->ReloadApiKeys().ok());
  EXPECT_TRUE(Client(carol)->GetModelInfo("").ok());
  EXPECT_EQ(Client(kAliceSecret)->GetModelInfo("").status().code(),
            absl::StatusCode::kUnauthenticated);
  testing_util::WriteText(dir_.File("keys"), "broken line\n");
  EXPECT_FALSE(server_->ReloadApiKeys().ok());
  EXPECT_TRUE(Client(carol)->GetModelInfo("").ok()) << "a bad file keeps the keys in force";
}

// Revoking a key (SIGHUP after removing it) ends its open streams; a new
// secret under the same key id owns nothing of the old secret's.
TEST_F(SecureServer, RevokingAKeyEndsItsStreamsAndANewSecretOwnsNothing) {
  Start({});
  auto alice = Client(kAliceSecret), bob = Client(kBobSecret);
  v1::CreateSessionRequest paced = Tokens();
  paced.set_unpaced(false);
  absl::StatusOr<v1::CreateSessionResponse> a = alice->CreateSession(paced);
  absl::StatusOr<v1::CreateSessionResponse> b = bob->CreateSession(paced);
  ASSERT_TRUE(a.ok() && b.ok());
  absl::Notification streaming;
  absl::Status alice_end;
  int64_t alice_frames = 0;
  std::thread reader([&] {
    alice_end = alice->Subscribe(a->session_id(), nullptr, [&](const v1::FrameChunk& ch) {
      alice_frames += ch.time_codes_size();
      if (!streaming.HasBeenNotified()) streaming.Notify();
      return true;
    });
  });
  ASSERT_TRUE(streaming.WaitForNotificationWithTimeout(absl::Seconds(10)));
  // alice is removed, bob gets a new secret under the same id.
  const std::string bob2 = "bob-second-secret-0123";
  testing_util::WriteText(dir_.File("keys"), "bob:" + bob2 + "\nops:" + kAdminSecret + ":admin\n");
  ASSERT_TRUE(server_->ReloadApiKeys().ok());
  reader.join();  // the stream ended by itself
  EXPECT_EQ(alice_end.code(), absl::StatusCode::kUnauthenticated) << alice_end;
  EXPECT_NE(alice_end.message().find("revoked"), std::string::npos) << alice_end;
  EXPECT_GT(alice_frames, 0);
  EXPECT_EQ(alice->PushTokens(a->session_id(), {{1, 5}}, false).status().code(),
            absl::StatusCode::kUnauthenticated);
  // bob's old session went with the old secret: the new one finds nothing.
  auto bob_again = Client(bob2);
  EXPECT_EQ(bob_again->PushTokens(b->session_id(), {{1, 5}}, false).status().code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(bob_again->CloseSession(b->session_id()).status().code(), absl::StatusCode::kNotFound);
  // The new secret works for sessions of its own.
  absl::StatusOr<v1::CreateSessionResponse> c = bob_again->CreateSession(Tokens());
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_TRUE(bob_again->PushTokens(c->session_id(), {{1, 5}}, false).ok());
}

TEST(ApiKeys, ParsingAndComparison) {
  absl::StatusOr<std::vector<ApiKey>> k =
      ParseApiKeys("a:0123456789abcdef\n# c\n\nb:fedcba9876543210:admin\n", "f");
  ASSERT_TRUE(k.ok()) << k.status();
  ASSERT_EQ(k->size(), 2u);
  EXPECT_FALSE((*k)[0].admin);
  EXPECT_TRUE((*k)[1].admin);
  for (const char* bad : {"a:short", "a:0123456789abcdef:root", ":0123456789abcdef",
                          "a:0123456789abcdef\na:fedcba9876543210",
                          "a:0123456789abcdef\nb:0123456789abcdef", "# nothing\n"}) {
    absl::StatusOr<std::vector<ApiKey>> r = ParseApiKeys(bad, "keys.txt");
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_NE(r.status().message().find("keys.txt"), std::string::npos) << r.status();
  }
  EXPECT_TRUE(ConstantTimeEquals("abc", "abc"));
  EXPECT_FALSE(ConstantTimeEquals("abc", "abd"));
  EXPECT_FALSE(ConstantTimeEquals("abc", "abcd"));
  EXPECT_FALSE(ConstantTimeEquals("", "a"));
  EXPECT_TRUE(ConstantTimeEquals("", ""));
}

// ---- TLS and mTLS, with certificates made here by openssl.

int Sh(const std::string& cmd) {
  const int rc = std::system(("(" + cmd + ") >/dev/null 2>&1").c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

class TlsServer : public SecureServer {
 protected:
  void SetUp() override {
    if (Sh("command -v openssl") != 0)
      GTEST_SKIP() << "openssl is not installed (deploy/install-deps.sh)";
    const std::string d = dir_.path();
    const std::string ext = dir_.File("san.ext");
    testing_util::WriteText(ext, "subjectAltName=IP:127.0.0.1,DNS:localhost\n");
    ASSERT_EQ(Sh("cd " + d +
                 " && openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=test-ca "
                 "-keyout ca.key -out ca.pem"),
              0);
    for (const std::string who : {"server", "client"}) {
      ASSERT_EQ(Sh("cd " + d + " && openssl req -newkey rsa:2048 -nodes -subj /CN=" + who +
                   " -keyout " + who + ".key -out " + who + ".csr && openssl x509 -req -in " + who +
                   ".csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 2 -extfile san.ext -out " +
                   who + ".pem"),
                0);
    }
  }
  std::shared_ptr<grpc::Channel> Channel(const TlsFiles& tls) {
    absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> c = ChannelCredentials(tls);
    EXPECT_TRUE(c.ok()) << c.status();
    return grpc::CreateChannel(absl::StrCat("127.0.0.1:", port_), *c);
  }
  ServerOptions Tls(bool mutual) {
    ServerOptions o;
    o.tls_cert_file = dir_.File("server.pem");
    o.tls_key_file = dir_.File("server.key");
    if (mutual) o.tls_client_ca_file = dir_.File("ca.pem");
    return o;
  }
};

// With TLS and keys, a call without a valid key is refused when its headers
// arrive: its message (here 4 MB of segments) is never parsed — the service
// never sees the call — and health checks still need no key.
TEST_F(TlsServer, CallsWithoutAKeyAreRefusedBeforeTheirMessageIsRead) {
  Start(Tls(false));
  ClientOptions o;
  o.deadline = absl::Seconds(10);
  MotionClient nobody(Channel({dir_.File("ca.pem"), "", ""}), o);
  std::vector<std::pair<int, int>> huge(600000, {1, 1});
  for (const std::string key : {"", "Bearer wrong-secret-0123456789", "garbage"}) {
    ClientOptions ko = o;
    ko.api_key = key.rfind("Bearer ", 0) == 0 ? key.substr(7) : key;
    MotionClient c(Channel({dir_.File("ca.pem"), "", ""}), ko);
    absl::Status st = c.PushTokens(std::string(32, 'a'), huge, false).status();
    EXPECT_EQ(st.code(), absl::StatusCode::kUnauthenticated) << key << ": " << st;
  }
  EXPECT_EQ(server_->metrics().Rejected("unauthenticated_at_call_start").Value(), 3.0);
  EXPECT_EQ(server_->metrics().Rejected("unauthenticated").Value(), 0.0)
      << "the service was handed the call";
  auto health = grpc::health::v1::Health::NewStub(Channel({dir_.File("ca.pem"), "", ""}));
  grpc::ClientContext ctx;
  grpc::health::v1::HealthCheckRequest req;
  grpc::health::v1::HealthCheckResponse resp;
  EXPECT_TRUE(health->Check(&ctx, req, &resp).ok());
  EXPECT_EQ(resp.status(), grpc::health::v1::HealthCheckResponse::SERVING);
  // A valid key goes through to the service.
  ClientOptions ao = o;
  ao.api_key = kAliceSecret;
  MotionClient alice(Channel({dir_.File("ca.pem"), "", ""}), ao);
  EXPECT_TRUE(alice.GetModelInfo("").ok());
}

TEST_F(TlsServer, PlaintextClientsCannotTalkToATlsPort) {
  Start(Tls(false));
  ClientOptions o;
  o.api_key = kAliceSecret;
  o.deadline = absl::Seconds(3);
  MotionClient plain(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", port_), grpc::InsecureChannelCredentials()),
      o);
  EXPECT_EQ(plain.GetModelInfo("").status().code(), absl::StatusCode::kUnavailable);
  MotionClient tls(Channel({dir_.File("ca.pem"), "", ""}), o);
  absl::StatusOr<v1::ModelInfo> info = tls.GetModelInfo("");
  EXPECT_TRUE(info.ok()) << info.status();
}

TEST_F(TlsServer, MutualTlsNeedsAClientCertificate) {
  Start(Tls(true));
  ClientOptions o;
  o.api_key = kAliceSecret;
  o.deadline = absl::Seconds(3);
  MotionClient anonymous(Channel({dir_.File("ca.pem"), "", ""}), o);
  EXPECT_FALSE(anonymous.GetModelInfo("").ok());
  MotionClient with_cert(
      Channel({dir_.File("ca.pem"), dir_.File("client.pem"), dir_.File("client.key")}), o);
  absl::StatusOr<v1::ModelInfo> info = with_cert.GetModelInfo("");
  EXPECT_TRUE(info.ok()) << info.status();
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> half =
      ChannelCredentials({"", dir_.File("client.pem"), ""});
  EXPECT_EQ(half.status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace undriven
