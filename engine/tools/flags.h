// Minimal command-line flags for the engine's tools: "--name=value",
// "--name value", "--flag" (boolean true) and positional arguments. A config
// file of "name = value" lines (# comments) can supply defaults via --config;
// flags on the command line win. Unknown flags are an error naming them.
#ifndef UNDRIVEN_ENGINE_TOOLS_FLAGS_H_
#define UNDRIVEN_ENGINE_TOOLS_FLAGS_H_

#include <cstdint>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace undriven {

class Flags {
 public:
  // `known` lists every accepted flag name (without dashes).
  absl::Status Parse(int argc, char** argv, const std::set<std::string>& known);

  const std::vector<std::string>& positional() const { return positional_; }
  bool Has(const std::string& name) const { return values_.count(name) > 0; }
  std::string Str(const std::string& name, const std::string& def) const;
  // These record a parse error for a malformed value; check status() after reading.
  int64_t Int(const std::string& name, int64_t def);
  double Double(const std::string& name, double def);
  bool Bool(const std::string& name, bool def);
  const absl::Status& status() const { return status_; }
  // All values, for recording the exact configuration of a run.
  const std::map<std::string, std::string>& values() const { return values_; }

 private:
  absl::Status LoadConfigFile(const std::string& path, const std::set<std::string>& known);

  std::map<std::string, std::string> values_;
  std::vector<std::string> positional_;
  absl::Status status_;
};

}  // namespace undriven

#endif  // UNDRIVEN_ENGINE_TOOLS_FLAGS_H_
