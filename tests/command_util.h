// Running the project's binaries from a test: a shell command's exit code
// and output, and the shell lines that start a server on the shipped face.
#ifndef UNDRIVEN_TESTS_COMMAND_UTIL_H_
#define UNDRIVEN_TESTS_COMMAND_UTIL_H_

#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <string>

namespace undriven {
namespace testing_util {

struct CommandResult {
  int code;            // the exit status; -1 when it did not exit normally
  std::string output;  // stdout and stderr together
};

inline CommandResult RunCommand(const std::string& cmd) {
  std::string out;
  FILE* p = ::popen((cmd + " 2>&1").c_str(), "r");
  std::array<char, 4096> buf;
  while (size_t n = std::fread(buf.data(), 1, buf.size(), p)) out.append(buf.data(), n);
  const int status = ::pclose(p);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
}

// Shell lines (for `bash -c`) that start `server` on the shipped face model
// on a free port, with `flags` added, and set $log (its output), $pid and
// $port.
inline std::string StartShippedFaceServer(const std::string& server, const std::string& models,
                                          const std::string& flags = "") {
  return "log=$(mktemp); " + server + " --model_root=" + models +
         " --models=face --port=0 --admin_port=-1 --metrics_port=0 --drain_seconds=0 " + flags +
         " > $log 2>&1 & pid=$!; "
         "for i in $(seq 100); do grep -q listening $log && break; sleep 0.1; done; "
         "port=$(sed -n \"s/^listening on port //p\" $log); ";
}

// How many times `needle` occurs in `text`.
inline size_t Count(const std::string& text, const std::string& needle) {
  size_t n = 0;
  for (size_t at = 0; (at = text.find(needle, at)) != std::string::npos; at += needle.size()) ++n;
  return n;
}

}  // namespace testing_util
}  // namespace undriven

#endif  // UNDRIVEN_TESTS_COMMAND_UTIL_H_
