#include "engine/util/numbers.h"

#include <cmath>
#include <cstdlib>

#include "absl/strings/strip.h"

namespace undriven {

bool ParseFiniteDouble(absl::string_view text, double* out) {
  text = absl::StripAsciiWhitespace(text);
  if (text.empty() || text.size() > 64) return false;
  char buf[65];
  text.copy(buf, text.size());
  buf[text.size()] = '\0';
  char* end = nullptr;
  const double v = std::strtod(buf, &end);
  if (end != buf + text.size() || !std::isfinite(v)) return false;
  *out = v;
  return true;
}

}  // namespace undriven
