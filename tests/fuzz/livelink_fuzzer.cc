// libFuzzer target: the Live Link Face CSV parser on arbitrary text.
#include <cstddef>
#include <cstdint>
#include <cstdlib>

#include "engine/data/livelink.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const absl::string_view text(reinterpret_cast<const char*>(data), size);
  absl::StatusOr<undriven::LiveLinkTake> take = undriven::ParseLiveLinkCsv(text, "fuzz.csv");
  if (take.ok() && !take->values.allFinite()) std::abort();  // parsed values are numbers
  return 0;
}
