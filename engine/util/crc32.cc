#include "engine/util/crc32.h"

#include <zlib.h>

namespace undriven {

// zlib's crc32 is the same CRC (and the same chaining convention), computed
// several bytes a step: ~7x the rate of a byte-at-a-time table here, which
// matters because every hot reload checksums the whole checkpoint.
uint32_t Crc32(absl::string_view data, uint32_t crc) {
  return static_cast<uint32_t>(crc32_z(crc, reinterpret_cast<const Bytef*>(data.data()),
                                       static_cast<z_size_t>(data.size())));
}

}  // namespace undriven
