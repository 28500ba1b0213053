#include "engine/util/command_line.h"

#include <algorithm>
#include <cstdio>
#include <cstdlib>

#include "absl/flags/commandlineflag.h"
#include "absl/flags/reflection.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

bool IsHelp(absl::string_view name) {
  return name == "help" || name == "h" || name == "helpfull" || name == "?";
}

// A flag this binary defines (Abseil's own, e.g. from a linked library, do not count).
absl::CommandLineFlag* Find(absl::string_view name) {
  absl::CommandLineFlag* f = absl::FindCommandLineFlag(name);
  return f != nullptr && !f->IsRetired() ? f : nullptr;
}

// Sets one flag. `value` null: the argument had no "=value".
absl::Status SetFlag(absl::string_view name, const std::string* value, ParsedCommandLine* out) {
  absl::CommandLineFlag* flag = Find(name);
  std::string v;
  if (flag == nullptr && absl::StartsWith(name, "no")) {
    // --noname for a boolean --name.
    absl::CommandLineFlag* neg = Find(name.substr(2));
    if (neg != nullptr && neg->IsOfType<bool>()) {
      if (value != nullptr)
        return absl::InvalidArgumentError(absl::StrCat("--", name, " takes no value"));
      flag = neg;
      name = name.substr(2);
      v = "false";
      value = &v;
    }
  }
  if (flag == nullptr) return absl::InvalidArgumentError(absl::StrCat("unknown flag --", name));
  if (value == nullptr) {
    if (!flag->IsOfType<bool>())
      return absl::InvalidArgumentError(absl::StrCat("--", name, " needs a value"));
    v = "true";
    value = &v;
  }
  std::string error;
  if (!flag->ParseFrom(*value, &error)) {
    return absl::InvalidArgumentError(absl::StrCat("--", name, "=", *value, ": ", error));
  }
  out->specified[std::string(name)] = *value;
  return absl::OkStatus();
}

// Flags from a file of "--name=value" lines; those already given on the
// command line keep their value.
absl::Status LoadFlagFile(const std::string& path, ParsedCommandLine* out) {
  absl::StatusOr<std::string> text = ReadFile(path);
  if (!text.ok())
    return absl::InvalidArgumentError(absl::StrCat("--flagfile: ", text.status().message()));
  const std::map<std::string, std::string> from_command_line = out->specified;
  int line_no = 0;
  for (absl::string_view line : absl::StrSplit(*text, '\n')) {
    ++line_no;
    line = absl::StripAsciiWhitespace(line);
    if (line.empty() || line[0] == '#') continue;
    const std::string where = absl::StrCat(path, ":", line_no, ": ");
    if (!absl::ConsumePrefix(&line, "--")) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, "expected '--name=value', got '", line, "'"));
    }
    const size_t eq = line.find('=');
    const std::string name(line.substr(0, eq));
    if (name == "flagfile")
      return absl::InvalidArgumentError(absl::StrCat(where, "nested --flagfile"));
    if (from_command_line.count(name) ||
        (absl::StartsWith(name, "no") && from_command_line.count(name.substr(2)))) {
      continue;
    }
    const std::string value(eq == absl::string_view::npos ? "" : line.substr(eq + 1));
    absl::Status s = SetFlag(name, eq == absl::string_view::npos ? nullptr : &value, out);
    if (!s.ok()) return absl::InvalidArgumentError(absl::StrCat(where, s.message()));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<ParsedCommandLine> ParseCommandLine(int argc, char** argv) {
  ParsedCommandLine out;
  std::vector<std::string> flagfiles;
  bool flags_done = false;
  for (int i = 1; i < argc; ++i) {
    absl::string_view arg = argv[i];
    if (flags_done || arg.size() < 2 || arg[0] != '-') {
      out.positional.emplace_back(arg);
      continue;
    }
    if (arg == "--") {
      flags_done = true;
      continue;
    }
    absl::ConsumePrefix(&arg, "-");
    absl::ConsumePrefix(&arg, "-");
    const size_t eq = arg.find('=');
    const std::string name(arg.substr(0, eq));
    std::string value(eq == absl::string_view::npos ? "" : arg.substr(eq + 1));
    bool has_value = eq != absl::string_view::npos;
    if (IsHelp(name)) {
      out.help = true;
      continue;
    }
    // "--name value" for flags that need one.
    absl::CommandLineFlag* flag = Find(name);
    if (!has_value && (name == "flagfile" || (flag != nullptr && !flag->IsOfType<bool>())) &&
        i + 1 < argc) {
      value = argv[++i];
      has_value = true;
    }
    if (name == "flagfile") {
      if (!has_value || value.empty())
        return absl::InvalidArgumentError("--flagfile needs a file name");
      flagfiles.push_back(value);
      continue;
    }
    if (absl::Status s = SetFlag(name, has_value ? &value : nullptr, &out); !s.ok()) return s;
  }
  for (const std::string& f : flagfiles) {
    if (absl::Status s = LoadFlagFile(f, &out); !s.ok()) return s;
  }
  return out;
}

std::string FlagsHelp(absl::string_view usage) {
  std::map<std::string, std::vector<const absl::CommandLineFlag*>> by_file;
  for (const auto& [name, flag] : absl::GetAllFlags()) {
    if (flag->IsRetired() || absl::StrContains(flag->Filename(), "absl/")) continue;
    // The path from the project root ("server/main.cc"), not the build's.
    std::string file = flag->Filename();
    for (const char* top : {"engine/", "server/", "client/", "benchmarks/", "tests/"}) {
      const size_t at = file.rfind(std::string("/") + top);
      if (at != std::string::npos) {
        file = file.substr(at + 1);
        break;
      }
    }
    by_file[file].push_back(flag);
  }
  std::string out = absl::StrCat(usage, "\n");
  for (auto& [file, flags] : by_file) {
    std::sort(flags.begin(), flags.end(),
              [](const absl::CommandLineFlag* a, const absl::CommandLineFlag* b) {
                return a->Name() < b->Name();
              });
    absl::StrAppend(&out, "\nFlags from ", file, ":\n");
    for (const absl::CommandLineFlag* f : flags) {
      const std::string def = f->DefaultValue();
      absl::StrAppend(&out, "  --", f->Name(), " (default: ", def.empty() ? "none" : def,
                      ")\n      ", f->Help(), "\n");
    }
  }
  absl::StrAppend(
      &out,
      "\n  --flagfile=FILE\n      more flags, one --name=value a line; the command line wins\n"
      "  --help\n      this text\n");
  return out;
}

ParsedCommandLine ParseCommandLineOrExit(int argc, char** argv, absl::string_view usage) {
  absl::string_view base = argc > 0 ? argv[0] : "";
  if (size_t slash = base.rfind('/'); slash != absl::string_view::npos)
    base = base.substr(slash + 1);
  absl::StatusOr<ParsedCommandLine> p = ParseCommandLine(argc, argv);
  if (!p.ok()) {
    std::fprintf(stderr, "%s: %s\n(%s --help lists every flag)\n", std::string(base).c_str(),
                 std::string(p.status().message()).c_str(), std::string(base).c_str());
    std::exit(2);
  }
  if (p->help) {
    const std::string help = FlagsHelp(usage);
    std::fwrite(help.data(), 1, help.size(), stdout);
    std::exit(0);
  }
  return *std::move(p);
}

std::string JoinChoices(const std::vector<std::string>& choices) {
  std::string out;
  for (size_t i = 0; i < choices.size(); ++i) {
    if (i > 0) out += i + 1 == choices.size() ? " or " : ", ";
    out += choices[i];
  }
  return out;
}

absl::Status CheckChoice(absl::string_view flag, const std::string& value,
                         const std::vector<std::string>& choices) {
  if (std::find(choices.begin(), choices.end(), value) != choices.end()) return absl::OkStatus();
  return absl::InvalidArgumentError(
      absl::StrCat("--", flag, "=", value, ": must be ", JoinChoices(choices)));
}

int ExitCode(absl::string_view program, const absl::Status& status) {
  if (status.ok()) return 0;
  std::fprintf(stderr, "%s: %s\n", std::string(program).c_str(),
               std::string(status.message()).c_str());
  return status.code() == absl::StatusCode::kInvalidArgument ? 2 : 1;
}

}  // namespace undriven
