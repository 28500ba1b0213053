#include "engine/tools/flags.h"

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "engine/util/file.h"

namespace undriven {

absl::Status Flags::LoadConfigFile(const std::string& path, const std::set<std::string>& known) {
  absl::StatusOr<std::string> text = ReadFile(path);
  if (!text.ok()) return text.status();
  int line_no = 0;
  for (absl::string_view line : absl::StrSplit(*text, '\n')) {
    ++line_no;
    line = absl::StripAsciiWhitespace(line.substr(0, line.find('#')));
    if (line.empty()) continue;
    size_t eq = line.find('=');
    if (eq == absl::string_view::npos) {
      return absl::InvalidArgumentError(absl::StrCat(path, ":", line_no, ": expected 'name = value'"));
    }
    std::string name(absl::StripAsciiWhitespace(line.substr(0, eq)));
    if (!known.count(name)) {
      return absl::InvalidArgumentError(absl::StrCat(path, ":", line_no, ": unknown setting '", name, "'"));
    }
    if (!values_.count(name)) values_[name] = std::string(absl::StripAsciiWhitespace(line.substr(eq + 1)));
  }
  return absl::OkStatus();
}

absl::Status Flags::Parse(int argc, char** argv, const std::set<std::string>& known) {
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if (a.rfind("--", 0) != 0) {
      positional_.push_back(a);
      continue;
    }
    std::string name = a.substr(2), value = "true";
    size_t eq = name.find('=');
    if (eq != std::string::npos) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
    }
    if (!known.count(name)) return absl::InvalidArgumentError(absl::StrCat("unknown flag --", name));
    values_[name] = value;
  }
  if (values_.count("config")) {
    if (absl::Status s = LoadConfigFile(values_["config"], known); !s.ok()) return s;
  }
  return absl::OkStatus();
}

std::string Flags::Str(const std::string& name, const std::string& def) const {
  auto it = values_.find(name);
  return it == values_.end() ? def : it->second;
}

int64_t Flags::Int(const std::string& name, int64_t def) {
  auto it = values_.find(name);
  if (it == values_.end()) return def;
  int64_t v;
  if (!absl::SimpleAtoi(it->second, &v)) {
    status_ = absl::InvalidArgumentError(absl::StrCat("--", name, "=", it->second, " is not an integer"));
    return def;
  }
  return v;
}

double Flags::Double(const std::string& name, double def) {
  auto it = values_.find(name);
  if (it == values_.end()) return def;
  double v;
  if (!absl::SimpleAtod(it->second, &v)) {
    status_ = absl::InvalidArgumentError(absl::StrCat("--", name, "=", it->second, " is not a number"));
    return def;
  }
  return v;
}

bool Flags::Bool(const std::string& name, bool def) {
  auto it = values_.find(name);
  if (it == values_.end()) return def;
  if (it->second == "true" || it->second == "1") return true;
  if (it->second == "false" || it->second == "0") return false;
  status_ = absl::InvalidArgumentError(absl::StrCat("--", name, "=", it->second, " is not a boolean"));
  return def;
}

}  // namespace undriven
