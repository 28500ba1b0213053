// Command lines for the project's binaries: the flags are Abseil flags
// (ABSL_FLAG in each main, typed, with their defaults and help text); this
// reads argv into them with the exit codes our tools promise:
//
//   --help, -h, --helpfull   every flag of the binary with its default and
//                            meaning, on stdout; exit 0
//   unknown or malformed     one line naming the flag (and why), exit 2
//   --flagfile=FILE          more flags from FILE, one "--name=value" a line
//                            (# comments, blank lines); the command line wins
//                            over the file whatever their order
//
// Accepted forms: --name=value, --name value, --name / --noname (booleans),
// a single leading dash, and "--" to end the flags. Everything else is a
// positional argument (e.g. a subcommand).
#ifndef UNDRIVEN_ENGINE_UTIL_COMMAND_LINE_H_
#define UNDRIVEN_ENGINE_UTIL_COMMAND_LINE_H_

#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace undriven {

struct ParsedCommandLine {
  std::vector<std::string> positional;
  bool help = false;
  // Every flag set on the command line or in a flag file, by name, as given.
  std::map<std::string, std::string> specified;
};

// Sets this binary's flags from argv[1..]. InvalidArgument names the flag.
absl::StatusOr<ParsedCommandLine> ParseCommandLine(int argc, char** argv);

// `usage` (what the binary does and how it is called), then every flag
// defined outside Abseil itself, grouped by the file that defines it.
std::string FlagsHelp(absl::string_view usage);

// ParseCommandLine, then: help -> FlagsHelp on stdout and exit(0); error ->
// "<program>: <message>" and a hint to --help on stderr, exit(2).
ParsedCommandLine ParseCommandLineOrExit(int argc, char** argv, absl::string_view usage);

// "a, b or c": for errors that name the accepted values.
std::string JoinChoices(const std::vector<std::string>& choices);

// `value` if it is one of `choices`, else InvalidArgument "--flag=value: must
// be a, b or c".
absl::Status CheckChoice(absl::string_view flag, const std::string& value,
                         const std::vector<std::string>& choices);

// The exit code of a tool for a Status: 0 OK, 2 InvalidArgument (a bad
// command line or input), 1 otherwise. Prints "<program>: <message>".
int ExitCode(absl::string_view program, const absl::Status& status);

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_UTIL_COMMAND_LINE_H_
