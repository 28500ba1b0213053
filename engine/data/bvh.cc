#include "engine/data/bvh.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>

#include "Eigen/Geometry"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "engine/util/numbers.h"

namespace undriven {
namespace {

constexpr double kDegToRad = M_PI / 180.0;
constexpr int kMaxJoints = 4096;
constexpr int kMaxDepth = 256;

// Whitespace tokenizer that remembers line numbers.
class Tokens {
 public:
  Tokens(absl::string_view text, absl::string_view source) : text_(text), source_(source) {}

  // Next token, or empty at end of input.
  absl::string_view Next() {
    SkipSpace();
    size_t start = pos_;
    while (pos_ < text_.size() && !std::isspace(static_cast<unsigned char>(text_[pos_]))) ++pos_;
    return text_.substr(start, pos_ - start);
  }
  absl::string_view Peek() {
    size_t save = pos_;
    int save_line = line_;
    absl::string_view t = Next();
    pos_ = save;
    line_ = save_line;
    return t;
  }
  // Rest of the current line, trimmed (for "Frame Time:" and joint names with spaces).
  absl::string_view RestOfLine() {
    while (pos_ < text_.size() && (text_[pos_] == ' ' || text_[pos_] == '\t')) ++pos_;
    size_t start = pos_;
    while (pos_ < text_.size() && text_[pos_] != '\n' && text_[pos_] != '\r') ++pos_;
    absl::string_view s = text_.substr(start, pos_ - start);
    while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
    return s;
  }
  bool AtEnd() {
    SkipSpace();
    return pos_ >= text_.size();
  }
  int line() const { return line_; }

  absl::Status Error(absl::string_view what) const {
    return absl::InvalidArgumentError(absl::StrCat(source_, ":", line_, ": ", what));
  }

 private:
  void SkipSpace() {
    while (pos_ < text_.size() && std::isspace(static_cast<unsigned char>(text_[pos_]))) {
      if (text_[pos_] == '\n') ++line_;
      ++pos_;
    }
  }

  absl::string_view text_;
  absl::string_view source_;
  size_t pos_ = 0;
  int line_ = 1;
};

bool ParseChannel(absl::string_view t, BvhChannel* c) {
  static constexpr struct {
    const char* name;
    BvhChannel channel;
  } kNames[] = {{"Xposition", BvhChannel::kXposition}, {"Yposition", BvhChannel::kYposition},
                {"Zposition", BvhChannel::kZposition}, {"Xrotation", BvhChannel::kXrotation},
                {"Yrotation", BvhChannel::kYrotation}, {"Zrotation", BvhChannel::kZrotation}};
  for (const auto& n : kNames) {
    if (t == n.name) {
      *c = n.channel;
      return true;
    }
  }
  return false;
}

const char* ChannelName(BvhChannel c) {
  switch (c) {
    case BvhChannel::kXposition:
      return "Xposition";
    case BvhChannel::kYposition:
      return "Yposition";
    case BvhChannel::kZposition:
      return "Zposition";
    case BvhChannel::kXrotation:
      return "Xrotation";
    case BvhChannel::kYrotation:
      return "Yrotation";
    case BvhChannel::kZrotation:
      return "Zrotation";
  }
  return "?";
}

bool IsRotation(BvhChannel c) {
  return c == BvhChannel::kXrotation || c == BvhChannel::kYrotation || c == BvhChannel::kZrotation;
}

int RotationAxis(BvhChannel c) {
  return c == BvhChannel::kXrotation ? 0 : c == BvhChannel::kYrotation ? 1 : 2;
}

absl::Status ExpectToken(Tokens& tok, absl::string_view want) {
  absl::string_view t = tok.Next();
  if (t != want) {
    return tok.Error(absl::StrCat("expected '", want, "', found '",
                                  t.empty() ? "end of file" : std::string(t), "'"));
  }
  return absl::OkStatus();
}

absl::Status ParseOffset(Tokens& tok, Eigen::Vector3d* offset) {
  if (absl::Status s = ExpectToken(tok, "OFFSET"); !s.ok()) return s;
  for (int i = 0; i < 3; ++i) {
    absl::string_view t = tok.Next();
    if (!ParseFiniteDouble(t, &(*offset)[i])) {
      return tok.Error(absl::StrCat("bad OFFSET value '", t, "'"));
    }
  }
  return absl::OkStatus();
}

// Parses the body of a joint after its name: "{ OFFSET .. CHANNELS .. children }".
absl::Status ParseJointBody(Tokens& tok, int index, int depth, BvhSkeleton* sk) {
  if (depth > kMaxDepth) return tok.Error("joint hierarchy nested too deeply");
  if (absl::Status s = ExpectToken(tok, "{"); !s.ok()) return s;
  if (absl::Status s = ParseOffset(tok, &sk->joints[index].offset); !s.ok()) return s;
  if (absl::Status s = ExpectToken(tok, "CHANNELS"); !s.ok()) return s;
  absl::string_view count_tok = tok.Next();
  double count_d;
  if (!ParseFiniteDouble(count_tok, &count_d) || count_d < 0 || count_d > 6 ||
      count_d != std::floor(count_d)) {
    return tok.Error(absl::StrCat("bad CHANNELS count '", count_tok, "' (0 to 6)"));
  }
  int count = static_cast<int>(count_d);
  BvhJoint& j = sk->joints[index];
  j.first_channel = sk->num_channels;
  int rot_seen = 0;
  for (int i = 0; i < count; ++i) {
    absl::string_view t = tok.Next();
    BvhChannel c;
    if (!ParseChannel(t, &c)) return tok.Error(absl::StrCat("unknown channel '", t, "'"));
    for (BvhChannel prev : j.channels) {
      if (prev == c) return tok.Error(absl::StrCat("channel '", t, "' repeated"));
    }
    if (IsRotation(c)) ++rot_seen;
    j.channels.push_back(c);
  }
  if (rot_seen != 0 && rot_seen != 3) {
    return tok.Error(
        absl::StrCat("joint '", j.name, "' has ", rot_seen, " rotation channels; need 0 or 3"));
  }
  sk->num_channels += count;
  for (;;) {
    absl::string_view t = tok.Next();
    if (t == "}") return absl::OkStatus();
    if (t == "JOINT") {
      if (static_cast<int>(sk->joints.size()) >= kMaxJoints) return tok.Error("too many joints");
      absl::string_view name = tok.RestOfLine();
      if (name.empty()) return tok.Error("JOINT without a name");
      BvhJoint child;
      child.name = std::string(name);
      child.parent = index;
      sk->joints.push_back(std::move(child));
      int child_index = static_cast<int>(sk->joints.size()) - 1;
      if (absl::Status s = ParseJointBody(tok, child_index, depth + 1, sk); !s.ok()) return s;
    } else if (t == "End") {
      if (absl::Status s = ExpectToken(tok, "Site"); !s.ok()) return s;
      if (absl::Status s = ExpectToken(tok, "{"); !s.ok()) return s;
      sk->joints[index].has_end_site = true;
      if (absl::Status s = ParseOffset(tok, &sk->joints[index].end_site); !s.ok()) return s;
      if (absl::Status s = ExpectToken(tok, "}"); !s.ok()) return s;
    } else {
      return tok.Error(absl::StrCat("expected JOINT, End Site or '}', found '",
                                    t.empty() ? "end of file" : std::string(t), "'"));
    }
  }
}

Eigen::Matrix3d AxisRotation(int axis, double degrees) {
  return Eigen::AngleAxisd(degrees * kDegToRad, Eigen::Vector3d::Unit(axis)).toRotationMatrix();
}

// Appends `v` as text that ParseBvh reads back as a finite number close to it:
// `format` (a fixed or %g form users expect) when that text is short enough
// and parses back finite, else the shortest form that round-trips exactly
// (%.17g). A value the parser accepted (finite, at most 64 characters) can
// print as 300 digits under %f (past the parser's 64) or vanish to 0 (a 1e-10
// frame time under %.9f, which the parser then rejects).
void AppendNumber(const absl::FormatSpec<double>& format, double v, std::string* out) {
  std::string text = absl::StrFormat(format, v);
  double back;
  if (text.size() > 40 || !ParseFiniteDouble(text, &back) || (back == 0) != (v == 0)) {
    text = absl::StrFormat("%.17g", v);
  }
  out->append(text);
}

void AppendOffset(const Eigen::Vector3d& offset, std::string* out) {
  absl::StrAppend(out, "OFFSET");
  for (int i = 0; i < 3; ++i) {
    out->push_back(' ');
    AppendNumber("%.6f", offset[i], out);
  }
  out->push_back('\n');
}

void AppendHierarchy(const BvhSkeleton& sk, int index, int depth, std::string* out) {
  const BvhJoint& j = sk.joints[index];
  std::string pad(2 * depth, ' ');
  absl::StrAppend(out, pad, j.parent < 0 ? "ROOT " : "JOINT ", j.name, "\n", pad, "{\n");
  absl::StrAppend(out, pad, "  ");
  AppendOffset(j.offset, out);
  absl::StrAppend(out, pad, "  CHANNELS ", j.channels.size());
  for (BvhChannel c : j.channels) absl::StrAppend(out, " ", ChannelName(c));
  absl::StrAppend(out, "\n");
  for (int c = index + 1; c < static_cast<int>(sk.joints.size()); ++c) {
    if (sk.joints[c].parent == index) AppendHierarchy(sk, c, depth + 1, out);
  }
  if (j.has_end_site) {
    absl::StrAppend(out, pad, "  End Site\n", pad, "  {\n");
    absl::StrAppend(out, pad, "    ");
    AppendOffset(j.end_site, out);
    absl::StrAppend(out, pad, "  }\n");
  }
  absl::StrAppend(out, pad, "}\n");
}

}  // namespace

int BvhSkeleton::FindJoint(absl::string_view name) const {
  for (size_t i = 0; i < joints.size(); ++i) {
    if (joints[i].name == name) return static_cast<int>(i);
  }
  return -1;
}

absl::StatusOr<BvhClip> ParseBvh(absl::string_view text, absl::string_view source) {
  Tokens tok(text, source);
  BvhClip clip;
  if (absl::Status s = ExpectToken(tok, "HIERARCHY"); !s.ok()) return s;
  while (tok.Peek() == "ROOT") {
    tok.Next();
    absl::string_view name = tok.RestOfLine();
    if (name.empty()) return tok.Error("ROOT without a name");
    BvhJoint root;
    root.name = std::string(name);
    clip.skeleton.joints.push_back(std::move(root));
    int index = static_cast<int>(clip.skeleton.joints.size()) - 1;
    if (absl::Status s = ParseJointBody(tok, index, 0, &clip.skeleton); !s.ok()) return s;
  }
  if (clip.skeleton.joints.empty()) return tok.Error("no ROOT joint");
  if (absl::Status s = ExpectToken(tok, "MOTION"); !s.ok()) return s;
  if (absl::Status s = ExpectToken(tok, "Frames:"); !s.ok()) return s;
  absl::string_view frames_tok = tok.Next();
  double frames_d;
  if (!ParseFiniteDouble(frames_tok, &frames_d) || frames_d < 0 ||
      frames_d != std::floor(frames_d) || frames_d > 1e8) {
    return tok.Error(absl::StrCat("bad frame count '", frames_tok, "'"));
  }
  if (absl::Status s = ExpectToken(tok, "Frame"); !s.ok()) return s;
  if (absl::Status s = ExpectToken(tok, "Time:"); !s.ok()) return s;
  absl::string_view ft_tok = tok.Next();
  if (!ParseFiniteDouble(ft_tok, &clip.frame_time) || clip.frame_time <= 0 ||
      clip.frame_time > 10) {
    return tok.Error(absl::StrCat("bad frame time '", ft_tok, "' (seconds, > 0)"));
  }
  const int num_frames = static_cast<int>(frames_d);
  const int nc = clip.skeleton.num_channels;
  // Guard the allocation against a lying header: every value needs at least 2 bytes.
  // A frame of no channels still counts a byte, so "Frames: 100000000" over
  // zero channels cannot make the writer emit 100 MB from a 100-byte file.
  if (static_cast<double>(num_frames) * std::max(nc * 2, 1) > static_cast<double>(text.size())) {
    return tok.Error(absl::StrCat("header declares ", num_frames, " frames of ", nc,
                                  " channels but the file is too short for them"));
  }
  clip.values.resize(nc, num_frames);
  for (int f = 0; f < num_frames; ++f) {
    for (int c = 0; c < nc; ++c) {
      absl::string_view t = tok.Next();
      if (t.empty()) {
        return tok.Error(absl::StrCat("file ends in frame ", f + 1, " of ", num_frames,
                                      " (channel ", c + 1, " of ", nc, ")"));
      }
      if (!ParseFiniteDouble(t, &clip.values(c, f))) {
        return tok.Error(
            absl::StrCat("bad number '", t, "' in frame ", f + 1, ", channel ", c + 1));
      }
    }
  }
  if (!tok.AtEnd()) {
    return tok.Error(absl::StrCat("extra data after the ", num_frames, " declared frames"));
  }
  return clip;
}

std::string WriteBvhHierarchy(const BvhSkeleton& skeleton) {
  std::string out = "HIERARCHY\n";
  for (size_t i = 0; i < skeleton.joints.size(); ++i) {
    if (skeleton.joints[i].parent < 0) AppendHierarchy(skeleton, static_cast<int>(i), 0, &out);
  }
  return out;
}

std::string WriteBvh(const BvhClip& clip) {
  std::string out = WriteBvhHierarchy(clip.skeleton);
  absl::StrAppend(&out, "MOTION\nFrames: ", clip.num_frames(), "\n");
  absl::StrAppend(&out, "Frame Time: ");
  AppendNumber("%.9f", clip.frame_time, &out);
  out.push_back('\n');
  for (int f = 0; f < clip.num_frames(); ++f) {
    for (int c = 0; c < clip.values.rows(); ++c) {
      if (c > 0) out.push_back(' ');
      AppendNumber("%.9g", clip.values(c, f), &out);
    }
    out.push_back('\n');
  }
  return out;
}

bool JointHasRotation(const BvhJoint& j) {
  for (BvhChannel c : j.channels) {
    if (c == BvhChannel::kXrotation || c == BvhChannel::kYrotation || c == BvhChannel::kZrotation)
      return true;
  }
  return false;
}

Eigen::Vector3d JointLocalTranslation(const BvhJoint& j, const double* row) {
  Eigen::Vector3d t = j.offset;
  for (size_t i = 0; i < j.channels.size(); ++i) {
    double v = row[j.first_channel + i];
    switch (j.channels[i]) {
      case BvhChannel::kXposition:
        t.x() = v;
        break;
      case BvhChannel::kYposition:
        t.y() = v;
        break;
      case BvhChannel::kZposition:
        t.z() = v;
        break;
      default:
        break;
    }
  }
  return t;
}

void SetJointLocalTranslation(const BvhJoint& j, const Eigen::Vector3d& t, double* row) {
  for (size_t i = 0; i < j.channels.size(); ++i) {
    double* v = &row[j.first_channel + i];
    switch (j.channels[i]) {
      case BvhChannel::kXposition:
        *v = t.x();
        break;
      case BvhChannel::kYposition:
        *v = t.y();
        break;
      case BvhChannel::kZposition:
        *v = t.z();
        break;
      default:
        break;
    }
  }
}

Eigen::Matrix3d JointLocalRotation(const BvhJoint& joint, const double* frame_row) {
  Eigen::Matrix3d r = Eigen::Matrix3d::Identity();
  for (size_t i = 0; i < joint.channels.size(); ++i) {
    if (IsRotation(joint.channels[i])) {
      r = r * AxisRotation(RotationAxis(joint.channels[i]), frame_row[joint.first_channel + i]);
    }
  }
  return r;
}

void SetJointLocalRotation(const BvhJoint& joint, const Eigen::Matrix3d& r, double* frame_row) {
  int axes[3];
  int slots[3];
  int n = 0;
  for (size_t i = 0; i < joint.channels.size() && n < 3; ++i) {
    if (IsRotation(joint.channels[i])) {
      axes[n] = RotationAxis(joint.channels[i]);
      slots[n] = joint.first_channel + static_cast<int>(i);
      ++n;
    }
  }
  if (n != 3) return;
  // Eigen's eulerAngles(a0, a1, a2) solves r = R_a0(e0) * R_a1(e1) * R_a2(e2).
  Eigen::Vector3d e = r.eulerAngles(axes[0], axes[1], axes[2]);
  for (int k = 0; k < 3; ++k) frame_row[slots[k]] = e[k] / kDegToRad;
}

}  // namespace undriven
