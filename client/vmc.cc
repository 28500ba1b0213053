#include "client/vmc.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/ascii.h"
#include "client/livelink_udp.h"

namespace undriven {
namespace {

int Find(const std::vector<std::string>& names, const std::string& n) {
  auto it = std::find(names.begin(), names.end(), n);
  return it == names.end() ? -1 : static_cast<int>(it - names.begin());
}

float Clamp01(float v) { return std::min(1.0f, std::max(0.0f, v)); }

OscMessage Bone(const char* name, const std::array<float, 3>& p, const std::array<float, 4>& q) {
  OscMessage m("/VMC/Ext/Bone/Pos");
  m.String(name).Float(p[0]).Float(p[1]).Float(p[2]).Float(q[0]).Float(q[1]).Float(q[2]).Float(
      q[3]);
  return m;
}

}  // namespace

const std::vector<VmcPreset>& VmcVrm0Mapping() {
  static const auto* kMap = new std::vector<VmcPreset>{
      {"Blink", {"EyeBlinkLeft", "EyeBlinkRight"}},
      {"Blink_L", {"EyeBlinkLeft"}},
      {"Blink_R", {"EyeBlinkRight"}},
      {"A", {"JawOpen"}},
      {"I", {"MouthStretchLeft", "MouthStretchRight"}},
      {"U", {"MouthPucker"}},
      {"E", {"MouthLowerDownLeft", "MouthLowerDownRight"}},
      {"O", {"MouthFunnel"}},
      {"Joy", {"MouthSmileLeft", "MouthSmileRight"}},
      {"Angry", {"BrowDownLeft", "BrowDownRight"}},
      {"Sorrow", {"MouthFrownLeft", "MouthFrownRight", "BrowInnerUp"}},
      {"Fun", {"CheekSquintLeft", "CheekSquintRight"}},
      {"LookUp", {"EyeLookUpLeft", "EyeLookUpRight"}},
      {"LookDown", {"EyeLookDownLeft", "EyeLookDownRight"}},
      // The subject's left: the left eye looks out, the right eye in.
      {"LookLeft", {"EyeLookOutLeft", "EyeLookInRight"}},
      {"LookRight", {"EyeLookInLeft", "EyeLookOutRight"}},
  };
  return *kMap;
}

std::array<float, 4> UnityEulerToQuaternion(float pitch, float yaw, float roll) {
  // q = qY(yaw) * qX(pitch) * qZ(roll): Z applied first, then X, then Y.
  const double cx = std::cos(pitch / 2), sx = std::sin(pitch / 2);
  const double cy = std::cos(yaw / 2), sy = std::sin(yaw / 2);
  const double cz = std::cos(roll / 2), sz = std::sin(roll / 2);
  // qY * qX
  const double w1 = cy * cx, x1 = cy * sx, y1 = sy * cx, z1 = -sy * sx;
  // (qY * qX) * qZ
  const double w = w1 * cz - z1 * sz;
  const double x = x1 * cz + y1 * sz;
  const double y = y1 * cz - x1 * sz;
  const double z = w1 * sz + z1 * cz;
  return {static_cast<float>(x), static_cast<float>(y), static_cast<float>(z),
          static_cast<float>(w)};
}

absl::StatusOr<VmcFaceMapper> VmcFaceMapper::Create(const std::vector<std::string>& names,
                                                    VmcBlendNames which) {
  VmcFaceMapper m;
  m.names_ = which;
  for (int i = 0; i < 52; ++i) {
    const int f = Find(names, LiveLinkFaceOrder()[i]);
    if (f >= 0) m.arkit_.emplace_back(LiveLinkFaceOrder()[i], f);
  }
  if (m.arkit_.empty()) {
    return absl::InvalidArgumentError(
        "the model's features have no ARKit blendshape (is it a face model?)");
  }
  const std::vector<VmcPreset>& presets = VmcVrm0Mapping();
  m.preset_sources_.resize(presets.size());
  for (size_t p = 0; p < presets.size(); ++p) {
    for (const char* s : presets[p].sources) {
      const int f = Find(names, s);
      if (f >= 0) m.preset_sources_[p].push_back(f);
    }
  }
  m.blink_left_ = Find(names, "EyeBlinkLeft");
  m.blink_right_ = Find(names, "EyeBlinkRight");
  const char* head[3] = {"HeadYaw", "HeadPitch", "HeadRoll"};
  const char* eyes[2][3] = {{"LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll"},
                            {"RightEyeYaw", "RightEyePitch", "RightEyeRoll"}};
  for (int i = 0; i < 3; ++i) {
    m.head_[i] = Find(names, head[i]);
    for (int e = 0; e < 2; ++e) m.eyes_[e][i] = Find(names, eyes[e][i]);
  }
  return m;
}

int VmcFaceMapper::blendshapes_sent() const {
  return names_ == VmcBlendNames::kArkit ? static_cast<int>(arkit_.size())
                                         : static_cast<int>(VmcVrm0Mapping().size());
}

void VmcFaceMapper::Vrm0Presets(const float* v, std::vector<float>* out) const {
  const float l = blink_left_ >= 0 ? Clamp01(v[blink_left_]) : 0;
  const float r = blink_right_ >= 0 ? Clamp01(v[blink_right_]) : 0;
  const float both = std::min(l, r);
  const std::vector<VmcPreset>& presets = VmcVrm0Mapping();
  out->assign(presets.size(), 0.0f);
  for (size_t p = 0; p < presets.size(); ++p) {
    const absl::string_view name = presets[p].name;
    float value = 0;
    if (name == "Blink") {
      value = both;
    } else if (name == "Blink_L") {
      value = l - both;
    } else if (name == "Blink_R") {
      value = r - both;
    } else if (!preset_sources_[p].empty()) {
      for (int f : preset_sources_[p]) value += v[f];
      value = Clamp01(value / static_cast<float>(preset_sources_[p].size()));
    }
    (*out)[p] = value;
  }
}

std::array<float, 4> VmcFaceMapper::HeadRotation(const float* v) const {
  auto angle = [&](int f) { return f >= 0 ? v[f] : 0.0f; };
  return UnityEulerToQuaternion(angle(head_[1]), angle(head_[0]), angle(head_[2]));
}

std::vector<OscMessage> VmcFaceMapper::Frame(const float* v, double seconds) const {
  std::vector<OscMessage> out;
  out.reserve(arkit_.size() + 6);
  if (names_ == VmcBlendNames::kArkit) {
    for (const auto& [name, f] : arkit_) {
      out.emplace_back("/VMC/Ext/Blend/Val");
      out.back().String(name).Float(Clamp01(v[f]));
    }
  } else {
    std::vector<float> presets;
    Vrm0Presets(v, &presets);
    for (size_t p = 0; p < presets.size(); ++p) {
      out.emplace_back("/VMC/Ext/Blend/Val");
      out.back().String(VmcVrm0Mapping()[p].name).Float(presets[p]);
    }
  }
  out.emplace_back("/VMC/Ext/Blend/Apply");
  auto angle = [&](int f) { return f >= 0 ? v[f] : 0.0f; };
  out.push_back(Bone("Head", kVmcHeadRestPosition, HeadRotation(v)));
  const char* eye_bones[2] = {"LeftEye", "RightEye"};
  for (int e = 0; e < 2; ++e) {
    if (eyes_[e][0] < 0 && eyes_[e][1] < 0) continue;
    out.push_back(
        Bone(eye_bones[e], e == 0 ? kVmcLeftEyeRestPosition : kVmcRightEyeRestPosition,
             UnityEulerToQuaternion(angle(eyes_[e][1]), angle(eyes_[e][0]), angle(eyes_[e][2]))));
  }
  out.emplace_back("/VMC/Ext/OK");
  out.back().Int(1);
  out.emplace_back("/VMC/Ext/T");
  out.back().Float(static_cast<float>(seconds));
  return out;
}

std::array<float, 3> UnityQuaternionToEuler(const std::array<float, 4>& q) {
  const double x = q[0], y = q[1], z = q[2], w = q[3];
  // Quaternion.Euler is R = Ry(yaw) Rx(pitch) Rz(roll): R12 = -sin(pitch),
  // R02 / R22 = tan(yaw), R10 / R11 = tan(roll).
  const double r12 = 2 * (y * z - x * w);
  const double r02 = 2 * (x * z + y * w), r22 = 1 - 2 * (x * x + y * y);
  const double r10 = 2 * (x * y + z * w), r11 = 1 - 2 * (x * x + z * z);
  const double pitch = std::asin(std::clamp(-r12, -1.0, 1.0));
  return {static_cast<float>(pitch), static_cast<float>(std::atan2(r02, r22)),
          static_cast<float>(std::atan2(r10, r11))};
}

absl::StatusOr<VmcTrackerInput> VmcTrackerInput::Create(
    const std::vector<std::string>& feature_names) {
  VmcTrackerInput in;
  for (int k = 0; k < 52; ++k) {  // the 52 ARKit shapes lead the Live Link order
    const char* name = LiveLinkFaceOrder()[k];
    const int f = Find(feature_names, name);
    if (f >= 0) in.by_lower_name_.emplace_back(absl::AsciiStrToLower(name), f);
  }
  if (in.by_lower_name_.empty()) {
    return absl::InvalidArgumentError("the model has no ARKit blendshape to follow a tracker with");
  }
  std::sort(in.by_lower_name_.begin(), in.by_lower_name_.end());
  const char* head[3] = {"HeadYaw", "HeadPitch", "HeadRoll"};
  for (int i = 0; i < 3; ++i) in.head_[i] = Find(feature_names, head[i]);
  in.current_.assign(feature_names.size(), 0.0f);
  in.frame_ = in.current_;
  return in;
}

bool VmcTrackerInput::Add(const OscReceived& m) {
  const auto& a = m.args;
  if (m.address == "/VMC/Ext/Blend/Val") {
    if (a.size() != 2 || a[0].type != 's' || a[1].type != 'f' || !std::isfinite(a[1].f)) {
      ++ignored_;
      return false;
    }
    const std::string key = absl::AsciiStrToLower(a[0].s);
    auto it =
        std::lower_bound(by_lower_name_.begin(), by_lower_name_.end(), std::make_pair(key, -1));
    if (it == by_lower_name_.end() || it->first != key) {
      ++ignored_;
      return false;
    }
    current_[it->second] = Clamp01(a[1].f);
    return false;
  }
  if (m.address == "/VMC/Ext/Blend/Apply") {
    frame_ = current_;
    ++frames_;
    return true;
  }
  if (m.address == "/VMC/Ext/Bone/Pos" && !a.empty() && a[0].type == 's' && a[0].s == "Head") {
    bool ok = a.size() == 8;
    for (size_t i = 1; ok && i < a.size(); ++i) ok = a[i].type == 'f' && std::isfinite(a[i].f);
    const double n =
        ok ? std::sqrt(a[4].f * a[4].f + a[5].f * a[5].f + a[6].f * a[6].f + a[7].f * a[7].f) : 0;
    if (!ok || n < 0.5 || n > 2) {
      ++ignored_;
      return false;
    }
    const std::array<float, 3> e =
        UnityQuaternionToEuler({static_cast<float>(a[4].f / n), static_cast<float>(a[5].f / n),
                                static_cast<float>(a[6].f / n), static_cast<float>(a[7].f / n)});
    const float yaw_pitch_roll[3] = {e[1], e[0], e[2]};
    for (int i = 0; i < 3; ++i) {
      if (head_[i] >= 0) current_[head_[i]] = yaw_pitch_roll[i];
    }
    return false;
  }
  // Other VMC traffic (OK, T, Root, other bones) carries nothing a face uses.
  return false;
}

}  // namespace undriven
