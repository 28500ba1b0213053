#include "server/session_options.h"

namespace undriven {

TokenSourceChoice ResolveTokenSource(TokenSourceChoice source, TokenSourceChoice draw,
                                     TokenSourceKind model_default) {
  if (source == TokenSourceChoice::kModel) {
    source = model_default == TokenSourceKind::kAutoregressive ? TokenSourceChoice::kAutoregressive
             : model_default == TokenSourceKind::kClips        ? TokenSourceChoice::kClips
                                                               : TokenSourceChoice::kRandom;
  }
  if (source == TokenSourceChoice::kRandom) {
    if (draw == TokenSourceChoice::kModel) {
      draw = model_default == TokenSourceKind::kDataFrequency ? TokenSourceChoice::kDataFrequency
                                                              : TokenSourceChoice::kUniform;
    }
    source = draw;
  }
  return source;
}

int SessionModeIndex(const SessionOptions& o) {
  if (o.client_tokens) return 2;
  switch (o.source) {
    case TokenSourceChoice::kAutoregressive:
      return 1;
    case TokenSourceChoice::kClips:
      return 3;
    default:
      return 0;
  }
}

absl::Status PlayLabelsFromTakes(SessionOptions* o, bool mode_given, bool source_given) {
  if (o->action.empty() && o->style.empty()) return absl::OkStatus();
  const bool random_or_ar = o->source == TokenSourceChoice::kRandom ||
                            o->source == TokenSourceChoice::kUniform ||
                            o->source == TokenSourceChoice::kDataFrequency ||
                            o->source == TokenSourceChoice::kAutoregressive;
  if (!o->client_tokens && mode_given && random_or_ar) {
    return absl::InvalidArgumentError(
        "action / style: a label plays takes of it (MODE_AUTO_CLIPS, or MODE_TOKENS falling back "
        "to them), not random or autoregressive tokens");
  }
  if (!source_given) o->source = TokenSourceChoice::kClips;
  return absl::OkStatus();
}

}  // namespace undriven
