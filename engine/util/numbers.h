// Parsing numbers out of text files (BVH, Live Link CSV).
#ifndef UNDRIVEN_ENGINE_UTIL_NUMBERS_H_
#define UNDRIVEN_ENGINE_UTIL_NUMBERS_H_

#include "absl/strings/string_view.h"

namespace undriven {

// A finite decimal number, the whole of `text` once ASCII whitespace around it
// is stripped (at most 64 characters). False, with `out` untouched, otherwise.
bool ParseFiniteDouble(absl::string_view text, double* out);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_UTIL_NUMBERS_H_
