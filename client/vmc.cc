#include "client/vmc.h"

#include <algorithm>
#include <cmath>

#include "client/livelink_udp.h"

namespace undriven {
namespace {

int Find(const std::vector<std::string>& names, const std::string& n) {
  auto it = std::find(names.begin(), names.end(), n);
  return it == names.end() ? -1 : static_cast<int>(it - names.begin());
}

float Clamp01(float v) { return std::min(1.0f, std::max(0.0f, v)); }

OscMessage Bone(const char* name, const std::array<float, 4>& q) {
  OscMessage m("/VMC/Ext/Bone/Pos");
  m.String(name).Float(0).Float(0).Float(0).Float(q[0]).Float(q[1]).Float(q[2]).Float(q[3]);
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

std::vector<OscMessage> VmcFaceMapper::Frame(const float* v, double seconds) const {
  std::vector<OscMessage> out;
  out.reserve(arkit_.size() + 6);
  if (names_ == VmcBlendNames::kArkit) {
    for (const auto& [name, f] : arkit_) {
      out.emplace_back("/VMC/Ext/Blend/Val");
      out.back().String(name).Float(Clamp01(v[f]));
    }
  } else {
    const float l = blink_left_ >= 0 ? Clamp01(v[blink_left_]) : 0;
    const float r = blink_right_ >= 0 ? Clamp01(v[blink_right_]) : 0;
    const float both = std::min(l, r);
    const std::vector<VmcPreset>& presets = VmcVrm0Mapping();
    for (size_t p = 0; p < presets.size(); ++p) {
      const std::string name = presets[p].name;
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
      out.emplace_back("/VMC/Ext/Blend/Val");
      out.back().String(name).Float(value);
    }
  }
  out.emplace_back("/VMC/Ext/Blend/Apply");
  auto angle = [&](int f) { return f >= 0 ? v[f] : 0.0f; };
  out.push_back(
      Bone("Head", UnityEulerToQuaternion(angle(head_[1]), angle(head_[0]), angle(head_[2]))));
  const char* eye_bones[2] = {"LeftEye", "RightEye"};
  for (int e = 0; e < 2; ++e) {
    if (eyes_[e][0] < 0 && eyes_[e][1] < 0) continue;
    out.push_back(Bone(eye_bones[e], UnityEulerToQuaternion(angle(eyes_[e][1]), angle(eyes_[e][0]),
                                                            angle(eyes_[e][2]))));
  }
  out.emplace_back("/VMC/Ext/OK");
  out.back().Int(1);
  out.emplace_back("/VMC/Ext/T");
  out.back().Float(static_cast<float>(seconds));
  return out;
}

}  // namespace undriven
