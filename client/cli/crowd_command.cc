// `undriven crowd`: many characters over one stream.

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/cli/cli.h"
#include "client/client.h"
#include "engine/util/command_line.h"

namespace undriven {
namespace {

// "3,17,200-299" into ascending character indices inside a crowd of `count`.
absl::StatusOr<std::vector<uint32_t>> ParseCharacterSet(const std::string& text, int count) {
  std::vector<uint32_t> set;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipWhitespace())) {
    part = absl::StripAsciiWhitespace(part);
    const std::vector<absl::string_view> ends = absl::StrSplit(part, absl::MaxSplits('-', 1));
    uint32_t lo = 0, hi = 0;
    if (!absl::SimpleAtoi(ends[0], &lo) || !absl::SimpleAtoi(ends.back(), &hi) || hi < lo) {
      return absl::InvalidArgumentError(
          absl::StrCat("--watch: '", part, "' is not an index or a range lo-hi"));
    }
    if (hi >= static_cast<uint32_t>(count)) {
      return absl::InvalidArgumentError(absl::StrCat("--watch: ", hi, " is past the crowd's ",
                                                     count, " characters (0..", count - 1, ")"));
    }
    for (uint32_t c = lo; c <= hi; ++c) set.push_back(c);
  }
  if (set.empty()) return absl::InvalidArgumentError("--watch names no character");
  std::sort(set.begin(), set.end());
  set.erase(std::unique(set.begin(), set.end()), set.end());
  return set;
}

}  // namespace

// `undriven crowd`: a crowd over one stream. Checks what it receives as an
// avatar client must rely on it: ticks without gaps, every character once
// per tick, in order.
absl::Status CrowdCommand(MotionClient& client,
                          const std::map<std::string, std::string>& specified) {
  const int count = absl::GetFlag(FLAGS_count);
  if (count < 1) return absl::InvalidArgumentError("--count must be >= 1");
  const int first_char = absl::GetFlag(FLAGS_first_character);
  const int watched = absl::GetFlag(FLAGS_characters);
  if (first_char < 0 || first_char >= count)
    return absl::InvalidArgumentError(
        absl::StrCat("--first_character must be 0..", count - 1, " (--count=", count, ")"));
  if (watched < 0 || first_char + watched > count)
    return absl::InvalidArgumentError(absl::StrCat(
        "--first_character + --characters must be <= --count=", count, " (--characters=0: all)"));
  const uint32_t end_char = static_cast<uint32_t>(watched == 0 ? count : first_char + watched);
  // The characters each tick must carry, in order.
  std::vector<uint32_t> expect;
  const std::string watch = absl::GetFlag(FLAGS_watch);
  if (!watch.empty()) {
    if (specified.count("first_character") || specified.count("characters"))
      return absl::InvalidArgumentError(
          "--watch and --first_character / --characters are exclusive");
    absl::StatusOr<std::vector<uint32_t>> set = ParseCharacterSet(watch, count);
    if (!set.ok()) return set.status();
    expect = *std::move(set);
  } else {
    for (uint32_t c = static_cast<uint32_t>(first_char); c < end_char; ++c) expect.push_back(c);
  }
  std::string format = absl::GetFlag(FLAGS_format);
  if (!specified.count("format")) format = "summary";
  if (absl::Status s = CheckChoice("format", format, {"summary", "csv"}); !s.ok()) return s;
  const std::string out_path = absl::GetFlag(FLAGS_out);
  if (format == "csv" && out_path.empty())
    return absl::InvalidArgumentError("--format=csv writes a file: --out is required");
  const std::string mode = absl::GetFlag(FLAGS_mode);
  if (absl::Status s = CheckChoice("mode", mode, {"default", "random", "ar", "clips", "tokens"});
      !s.ok())
    return s;
  const double seconds = absl::GetFlag(FLAGS_seconds);
  if (!(seconds > 0)) return absl::InvalidArgumentError("--seconds must be > 0");
  const double fps = absl::GetFlag(FLAGS_fps);
  if (!(fps >= 0)) return absl::InvalidArgumentError("--fps must be >= 0");
  v1::CreateCrowdRequest req;
  v1::CreateSessionRequest* d = req.mutable_defaults();
  d->set_model(absl::GetFlag(FLAGS_model));
  d->set_mode(*ModeFromName(mode));  // one of CheckChoice's
  d->set_action(absl::GetFlag(FLAGS_action));
  d->set_style(absl::GetFlag(FLAGS_style));
  d->set_fps(fps);
  const uint64_t seed = absl::GetFlag(FLAGS_seed);
  d->set_seed(seed);
  d->set_top_k(absl::GetFlag(FLAGS_top_k));
  d->set_temperature(absl::GetFlag(FLAGS_temperature));
  req.set_count(static_cast<uint32_t>(count));
  req.set_encoding(absl::GetFlag(FLAGS_quantize) ? v1::CROWD_ENCODING_UINT16
                                                 : v1::CROWD_ENCODING_FLOAT);
  absl::StatusOr<v1::CreateCrowdResponse> crowd = client.CreateCrowd(req);
  if (!crowd.ok()) return FromServer(crowd.status());
  const v1::CrowdHeader& h = crowd->header();
  const int dim = h.stream().dim();
  const int64_t want_ticks = std::max<int64_t>(1, static_cast<int64_t>(seconds * h.stream().fps()));
  std::FILE* out = nullptr;
  if (format == "csv") {
    out = std::fopen(out_path.c_str(), "w");
    if (!out) return absl::NotFoundError(absl::StrCat("cannot write ", out_path));
    std::fprintf(out, "tick,character,sequence,time_code,token,model_version");
    for (const std::string& n : h.stream().feature_names()) std::fprintf(out, ",%s", n.c_str());
    std::fprintf(out, "\n");
  }
  std::fprintf(stderr, "crowd %s: %d characters of %s v%lld (%s), %d values each, %.0f fps, %s\n",
               h.crowd_id().c_str(), count, h.stream().model_name().c_str(),
               static_cast<long long>(h.stream().model_version()), h.stream().kind().c_str(), dim,
               h.stream().fps(), SeedNote(h.stream().seed(), seed != 0).c_str());
  int64_t ticks = 0, frames = 0, bytes = 0, messages = 0;
  uint64_t next_tick = 0;
  size_t pos = 0;  // of the tick's next character in `expect`
  absl::Status bad;
  std::vector<float> values;
  const auto t0 = std::chrono::steady_clock::now();
  auto last_print = t0;
  absl::Status st = client.SubscribeCrowd(
      h.crowd_id(), nullptr,
      [&](const v1::CrowdFrames& f) {
        if (Interrupted()) return false;
        if (absl::Status s = DecodeCrowdFrames(h, f, &values); !s.ok()) {
          bad = s;
          return false;
        }
        const bool named = f.character_indices_size() > 0;
        auto character = [&](uint32_t i) {
          return named ? f.character_indices(static_cast<int>(i)) : f.first_character() + i;
        };
        for (uint32_t i = 0; i < f.characters(); ++i) {
          if (f.tick() != next_tick || pos + i >= expect.size() ||
              character(i) != expect[pos + i]) {
            bad = absl::DataLossError(absl::StrCat(
                "expected tick ", next_tick, " with character ",
                pos + i < expect.size() ? absl::StrCat(expect[pos + i]) : "none (tick complete)",
                ", got tick ", f.tick(), " with character ", character(i)));
            return false;
          }
        }
        ++messages;
        bytes += static_cast<int64_t>(f.ByteSizeLong());
        frames += f.characters();
        if (out) {
          for (uint32_t i = 0; i < f.characters(); ++i) {
            const uint32_t c = character(i);
            const uint64_t seq = h.first_sequences(static_cast<int>(c)) + f.tick();
            std::fprintf(out, "%llu,%u,%llu,%.6f,%d,%lld",
                         static_cast<unsigned long long>(f.tick()), c,
                         static_cast<unsigned long long>(seq), seq / h.stream().fps(),
                         f.tokens(static_cast<int>(i)),
                         static_cast<long long>(f.model_versions(static_cast<int>(i))));
            for (int k = 0; k < dim; ++k)
              std::fprintf(out, ",%.6g", values[static_cast<size_t>(i) * dim + k]);
            std::fprintf(out, "\n");
          }
        }
        pos += f.characters();
        if (pos < expect.size()) return true;
        pos = 0;
        ++next_tick;
        ++ticks;
        const auto now = std::chrono::steady_clock::now();
        if (format == "summary" && now - last_print >= std::chrono::seconds(1)) {
          last_print = now;
          const double el = std::chrono::duration<double>(now - t0).count();
          std::printf("t=%.1fs ticks=%lld character_frames=%lld messages=%lld MB/s=%.2f\n", el,
                      static_cast<long long>(ticks), static_cast<long long>(frames),
                      static_cast<long long>(messages), bytes / el / 1e6);
          std::fflush(stdout);
        }
        return ticks < want_ticks;
      },
      watch.empty() ? static_cast<uint32_t>(first_char) : 0,
      watch.empty() ? static_cast<uint32_t>(watched) : 0,
      watch.empty() ? std::vector<uint32_t>{} : expect);
  if (out) std::fclose(out);
  absl::StatusOr<uint64_t> closed = client.CloseCrowd(h.crowd_id());
  if (!bad.ok()) return bad;
  const bool interrupted = Interrupted();
  if (!interrupted && !st.ok() && st.code() != absl::StatusCode::kCancelled) return FromServer(st);
  if (interrupted) SayInterrupted("crowd", ticks, "ticks");
  const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf(
      "crowd=%s characters=%d streamed=%s ticks=%lld character_frames=%lld expected=%lld "
      "gaps=0 messages=%lld bytes=%lld seconds=%.2f MB/s=%.2f\n",
      h.crowd_id().c_str(), count,
      (watch.empty() ? absl::StrCat(first_char, "..", end_char - 1)
                     : absl::StrCat(expect.size(), " watched"))
          .c_str(),
      static_cast<long long>(ticks), static_cast<long long>(frames),
      static_cast<long long>((interrupted ? ticks : want_ticks) *
                             static_cast<int64_t>(expect.size())),
      static_cast<long long>(messages), static_cast<long long>(bytes), el, bytes / el / 1e6);
  if (!closed.ok()) return FromServer(closed.status());
  return absl::OkStatus();
}

}  // namespace undriven
