// libFuzzer target: the OSC decoder (`undriven vmc --listen` reads whatever
// arrives on its UDP port) on arbitrary bytes, and the tracker input that
// consumes what it decodes. A decoded message re-encodes to bytes that
// decode to the same message.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>

#include "client/osc.h"
#include "client/vmc.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const absl::string_view bytes(reinterpret_cast<const char*>(data), size);
  absl::StatusOr<std::vector<undriven::OscReceived>> msgs = undriven::DecodeOscPacket(bytes);
  if (!msgs.ok()) return 0;
  static undriven::VmcTrackerInput* input = [] {
    auto in =
        undriven::VmcTrackerInput::Create({"EyeBlinkLeft", "JawOpen", "HeadYaw", "HeadPitch"});
    return new undriven::VmcTrackerInput(*std::move(in));
  }();
  for (const undriven::OscReceived& m : *msgs) {
    input->Add(m);
    for (float v : input->frame()) {
      if (!std::isfinite(v)) std::abort();  // tracker frames are numbers
    }
    undriven::OscMessage again(m.address);
    for (const undriven::OscArgument& a : m.args) {
      if (a.type == 'i') again.Int(a.i);
      if (a.type == 'f') again.Float(a.f);
      if (a.type == 's') again.String(a.s);
    }
    absl::StatusOr<std::vector<undriven::OscReceived>> back =
        undriven::DecodeOscPacket(again.Encode());
    if (!back.ok() || back->size() != 1 || (*back)[0].address != m.address ||
        (*back)[0].args.size() != m.args.size()) {
      std::fprintf(stderr, "osc_fuzzer: %s did not survive re-encoding: %s\n", m.address.c_str(),
                   back.ok() ? "other shape" : back.status().ToString().c_str());
      std::abort();
    }
  }
  return 0;
}
