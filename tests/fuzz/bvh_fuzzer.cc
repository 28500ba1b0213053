// libFuzzer target: the BVH parser on arbitrary text. A clip that parses
// must write back to text that parses to the same shape.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>

#include "engine/data/bvh.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const absl::string_view text(reinterpret_cast<const char*>(data), size);
  absl::StatusOr<undriven::BvhClip> clip = undriven::ParseBvh(text, "fuzz.bvh");
  if (!clip.ok()) return 0;
  absl::StatusOr<undriven::BvhClip> again =
      undriven::ParseBvh(undriven::WriteBvh(*clip), "rewritten.bvh");
  if (!again.ok()) {  // what we write, we must read
    std::fprintf(stderr, "bvh_fuzzer: the rewritten clip does not parse: %s\n",
                 again.status().ToString().c_str());
    std::abort();
  }
  if (again->skeleton.joints.size() != clip->skeleton.joints.size() ||
      again->values.cols() != clip->values.cols() || again->values.rows() != clip->values.rows()) {
    std::fprintf(stderr, "bvh_fuzzer: the rewritten clip has another shape\n");
    std::abort();
  }
  return 0;
}
