// ResumableSession (client/resume.h) against a fake server that sends what a
// broken or hostile replica could: chunks whose values do not fit their
// frames. The resume path itself is tested through nginx in cluster_test.
#include "client/resume.h"

#include <memory>
#include <string>
#include <vector>

#include "grpcpp/grpcpp.h"
#include "gtest/gtest.h"
#include "proto/undriven/v1/motion.grpc.pb.h"

namespace undriven {
namespace {

// A session of 2 values a frame at 30 fps whose stream sends `chunks`
// (frames, values) in order, then ends OK.
class FakeMotion final : public v1::MotionService::Service {
 public:
  explicit FakeMotion(std::vector<std::pair<int, int>> chunks) : chunks_(std::move(chunks)) {}

  grpc::Status CreateSession(grpc::ServerContext*, const v1::CreateSessionRequest*,
                             v1::CreateSessionResponse* r) override {
    r->set_session_id("s1");
    r->mutable_header()->set_session_id("s1");
    r->mutable_header()->set_model_name("m");
    r->mutable_header()->set_dim(2);
    r->mutable_header()->set_fps(30);
    return grpc::Status::OK;
  }
  grpc::Status Subscribe(grpc::ServerContext*, const v1::SubscribeRequest*,
                         grpc::ServerWriter<v1::FrameStreamMessage>* w) override {
    v1::FrameStreamMessage m;
    m.mutable_header()->set_session_id("s1");
    m.mutable_header()->set_dim(2);
    m.mutable_header()->set_fps(30);
    w->Write(m);
    uint64_t seq = 0;
    for (const auto& [frames, values] : chunks_) {
      m.Clear();
      v1::FrameChunk* c = m.mutable_chunk();
      c->set_first_sequence(seq);
      for (int i = 0; i < frames; ++i) {
        c->add_time_codes(static_cast<double>(seq + i) / 30);
        c->add_tokens(3);
      }
      for (int i = 0; i < values; ++i) c->add_values(0.5f + static_cast<float>(i));
      seq += static_cast<uint64_t>(frames);
      w->Write(m);
    }
    m.Clear();
    m.mutable_status()->set_code(0);
    m.mutable_status()->set_frames_sent(seq);
    w->Write(m);
    return grpc::Status::OK;
  }

 private:
  std::vector<std::pair<int, int>> chunks_;
};

struct Served {
  explicit Served(std::vector<std::pair<int, int>> chunks) : service(std::move(chunks)) {
    grpc::ServerBuilder b;
    int port = 0;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    b.RegisterService(&service);
    server = b.BuildAndStart();
    client = std::make_unique<MotionClient>(grpc::CreateChannel(
        "127.0.0.1:" + std::to_string(port), grpc::InsecureChannelCredentials()));
  }
  ~Served() { server->Shutdown(); }
  FakeMotion service;
  std::unique_ptr<grpc::Server> server;
  std::unique_ptr<MotionClient> client;
};

TEST(ResumableSession, WellFormedChunksArriveAsTheyCame) {
  Served s({{2, 4}, {3, 6}});
  absl::StatusOr<std::unique_ptr<ResumableSession>> r =
      ResumableSession::Create(s.client.get(), v1::CreateSessionRequest(), {});
  ASSERT_TRUE(r.ok()) << r.status();
  std::vector<v1::FrameChunk> got;
  absl::Status st = (*r)->Run([&](const v1::FrameChunk& c) {
    got.push_back(c);
    return true;
  });
  EXPECT_TRUE(st.ok()) << st;
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[1].first_sequence(), 2u);
  ASSERT_EQ(got[1].values_size(), 6);
  EXPECT_EQ(got[1].values(5), 5.5f);
  EXPECT_DOUBLE_EQ(got[1].time_codes(0), 2.0 / 30);
  EXPECT_EQ((*r)->resumes(), 0);
}

// A chunk whose values do not fit its frames ends the run with DataLoss
// naming the counts (not a resume: a replica that sends that would again),
// after the good chunks before it were delivered.
TEST(ResumableSession, AChunkWhoseValuesDoNotFitItsFramesEndsTheRunNamingIt) {
  Served s({{2, 4}, {2, 3}, {1, 2}});
  absl::StatusOr<std::unique_ptr<ResumableSession>> r =
      ResumableSession::Create(s.client.get(), v1::CreateSessionRequest(), {});
  ASSERT_TRUE(r.ok()) << r.status();
  int chunks = 0;
  absl::Status st = (*r)->Run([&](const v1::FrameChunk&) {
    ++chunks;
    return true;
  });
  EXPECT_EQ(st.code(), absl::StatusCode::kDataLoss) << st;
  EXPECT_NE(st.message().find("a chunk of 2 frames carries 3 values, not 4 (dim 2)"),
            std::string::npos)
      << st;
  EXPECT_EQ(chunks, 1);
  EXPECT_EQ((*r)->resumes(), 0);
}

}  // namespace
}  // namespace undriven
