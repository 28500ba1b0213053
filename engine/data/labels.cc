#include "engine/data/labels.h"

#include <cctype>
#include <filesystem>
#include <system_error>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "engine/util/file.h"

namespace undriven {
namespace {

namespace fs = std::filesystem;

// The integer after "key": in a flat JSON object; InvalidArgument otherwise.
absl::StatusOr<int> JsonInt(absl::string_view json, absl::string_view key,
                            const std::string& file) {
  const std::string quoted = absl::StrCat("\"", key, "\"");
  const size_t at = json.find(quoted);
  if (at == absl::string_view::npos) {
    return absl::InvalidArgumentError(absl::StrCat(file, ": no \"", key, "\" label"));
  }
  absl::string_view rest = json.substr(at + quoted.size());
  rest = absl::StripLeadingAsciiWhitespace(rest);
  if (!absl::ConsumePrefix(&rest, ":")) {
    return absl::InvalidArgumentError(absl::StrCat(file, ": \"", key, "\" has no value"));
  }
  rest = absl::StripLeadingAsciiWhitespace(rest);
  size_t n = 0;
  while (n < rest.size() && (std::isdigit(static_cast<unsigned char>(rest[n])) || rest[n] == '-'))
    ++n;
  int v = 0;
  if (n == 0 || !absl::SimpleAtoi(rest.substr(0, n), &v) || v < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat(file, ": \"", key, "\" is not a label number (want an integer >= 0)"));
  }
  return v;
}

absl::StatusOr<std::vector<std::string>> LabelNames(const std::string& path) {
  absl::StatusOr<std::string> text = ReadFile(path);
  if (!text.ok()) return text.status();
  std::vector<std::string> names;
  for (absl::string_view line : absl::StrSplit(*text, '\n')) {
    line = absl::StripAsciiWhitespace(line);
    if (line.empty()) continue;
    for (char c : line) {
      if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_') {
        return absl::InvalidArgumentError(absl::StrCat(path, ": line ", names.size() + 1,
                                                       " is not a label name ([A-Za-z0-9_-])"));
      }
    }
    names.emplace_back(StripDatasetPrefix(line));
  }
  return names;
}

}  // namespace

absl::string_view StripDatasetPrefix(absl::string_view name) {
  // "dataset-<digits>_"
  absl::string_view rest = name;
  if (!absl::ConsumePrefix(&rest, "dataset-")) return name;
  size_t n = 0;
  while (n < rest.size() && std::isdigit(static_cast<unsigned char>(rest[n]))) ++n;
  if (n == 0 || n >= rest.size() || rest[n] != '_' || n + 1 == rest.size()) return name;
  return rest.substr(n + 1);
}

absl::StatusOr<ClipLabels> ReadBodyLabels(const std::string& bvh_path) {
  fs::path p(bvh_path);
  fs::path json = p;
  json.replace_extension(".json");
  std::error_code ec;
  if (!fs::is_regular_file(json, ec)) return ClipLabels{};
  absl::StatusOr<std::string> text = ReadFile(json.string());
  if (!text.ok()) return text.status();
  absl::StatusOr<int> content = JsonInt(*text, "content", json.string());
  if (!content.ok()) return content.status();
  absl::StatusOr<int> style = JsonInt(*text, "style", json.string());
  if (!style.ok()) return style.status();
  const fs::path cfg = p.parent_path() / "cfg";
  ClipLabels out;
  for (int which = 0; which < 2; ++which) {
    const std::string file =
        (cfg / (which == 0 ? "content_label.txt" : "style_label.txt")).string();
    absl::StatusOr<std::vector<std::string>> names = LabelNames(file);
    if (!names.ok()) {
      return absl::InvalidArgumentError(absl::StrCat(
          json.string(), " has labels but their names cannot be read: ", names.status().message()));
    }
    const int i = which == 0 ? *content : *style;
    if (i >= static_cast<int>(names->size())) {
      return absl::InvalidArgumentError(absl::StrCat(json.string(), ": ",
                                                     which == 0 ? "content " : "style ", i,
                                                     " is past the ", names->size(), " in ", file));
    }
    (which == 0 ? out.action : out.style) = (*names)[i];
  }
  return out;
}

std::string FaceEmotionFromPath(absl::string_view path) {
  std::string stem = fs::path(std::string(path)).stem().string();
  absl::AsciiStrToLower(&stem);
  const absl::string_view first = absl::string_view(stem).substr(0, stem.find_first_of("_-. "));
  struct Word {
    const char* word;
    const char* emotion;
  };
  static constexpr Word kWords[] = {
      {"angry", "angry"},         {"anger", "angry"},
      {"calm", "calm"},           {"contempt", "contempt"},
      {"disgusted", "disgusted"}, {"disgust", "disgusted"},
      {"fearful", "fearful"},     {"fear", "fearful"},
      {"afraid", "fearful"},      {"happy", "happy"},
      {"happiness", "happy"},     {"joy", "happy"},
      {"neutral", "neutral"},     {"sad", "sad"},
      {"sadness", "sad"},         {"surprised", "surprised"},
      {"surprise", "surprised"},
  };
  for (const Word& w : kWords) {
    if (first == w.word) return w.emotion;
  }
  return "";
}

std::string MirrorLabel(absl::string_view name) {
  std::vector<std::string> parts = absl::StrSplit(name, '-');
  for (std::string& p : parts) {
    if (p == "left") {
      p = "right";
    } else if (p == "right") {
      p = "left";
    }
  }
  return absl::StrJoin(parts, "-");
}

}  // namespace undriven
