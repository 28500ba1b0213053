// CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320), as zlib and PNG use it.
#ifndef UNDRIVEN_ENGINE_UTIL_CRC32_H_
#define UNDRIVEN_ENGINE_UTIL_CRC32_H_

#include <cstdint>

#include "absl/strings/string_view.h"

namespace undriven {

// Returns the CRC-32 of `data`. Extend a running value by passing it as `crc`.
uint32_t Crc32(absl::string_view data, uint32_t crc = 0);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_UTIL_CRC32_H_
