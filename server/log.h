// Structured one-line logs on stderr: time, level, message ("ts=... level=... msg=\"...\"").
#ifndef UNDRIVEN_SERVER_LOG_H_
#define UNDRIVEN_SERVER_LOG_H_

#include <cstdio>
#include <string>

#include "absl/strings/str_replace.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace undriven {

inline void Log(const char* level, const std::string& msg) {
  std::string ts = absl::FormatTime("%Y-%m-%dT%H:%M:%E3SZ", absl::Now(), absl::UTCTimeZone());
  std::string quoted = absl::StrReplaceAll(msg, {{"\\", "\\\\"}, {"\"", "\\\""}, {"\n", "\\n"}});
  std::fprintf(stderr, "ts=%s level=%s msg=\"%s\"\n", ts.c_str(), level, quoted.c_str());
}
inline void LogInfo(const std::string& msg) { Log("info", msg); }
inline void LogWarning(const std::string& msg) { Log("warning", msg); }

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_LOG_H_
