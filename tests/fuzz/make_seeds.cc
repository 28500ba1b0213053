// Writes the fuzzers' seed corpora from the test fixtures:
//   make_seeds DIR   ->  DIR/{bvh,livelink,checkpoint,request,osc}/seed-*
#include <cstdio>
#include <filesystem>
#include <string>

#include "client/osc.h"
#include "engine/checkpoint/checkpoint.h"
#include "proto/undriven/v1/motion.pb.h"
#include "test_model.h"
#include "test_util.h"

namespace {

void Write(const std::string& dir, const std::string& name, const std::string& bytes) {
  std::filesystem::create_directories(dir);
  undriven::testing_util::WriteText(dir + "/" + name, bytes);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: make_seeds DIR\n");
    return 2;
  }
  namespace tu = undriven::testing_util;
  const std::string root = argv[1];
  {
    undriven::OscMessage val("/VMC/Ext/Blend/Val");
    val.String("JawOpen").Float(0.5f);
    undriven::OscMessage head("/VMC/Ext/Bone/Pos");
    head.String("Head").Float(0).Float(0).Float(0).Float(0).Float(0.1f).Float(0).Float(0.995f);
    const std::string apply = undriven::OscMessage("/VMC/Ext/Blend/Apply").Encode();
    Write(root + "/osc", "seed-message", val.Encode());
    Write(
        root + "/osc", "seed-bundle",
        undriven::EncodeOscBundle({val.Encode(), head.Encode(), apply}, undriven::kOscImmediately));
  }
  Write(root + "/bvh", "seed-6ch", tu::SixChannelBvh(4, 30));
  Write(root + "/bvh", "seed-3ch", tu::ThreeChannelBvh(3, 60));
  Write(root + "/livelink", "seed-60", tu::LiveLinkCsv(5, 60, 60));
  Write(root + "/livelink", "seed-alt", tu::LiveLinkCsv(4, 30, 60, /*alt_header=*/true));
  Write(root + "/checkpoint", "seed-prior", undriven::EncodeCheckpoint(tu::MakeTestModel(1, true)));
  Write(root + "/checkpoint", "seed-plain",
        undriven::EncodeCheckpoint(tu::MakeTestModel(2, false, 8, 5)));
  undriven::v1::CreateSessionRequest create;
  create.set_mode(undriven::v1::MODE_TOKENS);
  create.set_fps(30);
  create.set_seed(7);
  for (int i = 0; i < 8; ++i) create.add_initial_frames(0.1f * i);
  Write(root + "/request", "seed-create", std::string(1, '\x24') + create.SerializeAsString());
  undriven::v1::PushTokensRequest push;
  push.set_session_id("0123456789abcdef0123456789abcdef");
  for (int i = 0; i < 4; ++i) {
    auto* s = push.add_segments();
    s->set_token(i);
    s->set_frames(20);
  }
  Write(root + "/request", "seed-push", std::string(1, '\x01') + push.SerializeAsString());
  undriven::v1::DriveRequest drive;
  *drive.mutable_create() = create;
  *drive.mutable_push() = push;
  Write(root + "/request", "seed-drive", std::string(1, '\x26') + drive.SerializeAsString());
  undriven::v1::CreateCrowdRequest crowd;
  crowd.mutable_defaults()->set_fps(30);
  crowd.set_count(5);
  crowd.set_encoding(undriven::v1::CROWD_ENCODING_UINT16);
  auto* character = crowd.add_characters();
  character->set_index(2);
  character->set_first_sequence(90);
  for (int i = 0; i < 4; ++i) character->add_initial_frames(0.2f * i);  // 2 frames of dim 2
  Write(root + "/request", "seed-crowd", std::string(1, '\x27') + crowd.SerializeAsString());
  return 0;
}
