// The page's character, built-in or a VRM, and what the streams do to it.
//
// Both are humanoids in the VRM 1.0 convention (glTF axes, facing +Z, the
// T-pose the identity), so one path drives either: the body stream's
// humanoid local rotations (the VMC body bridge's retargeting, sent by
// `undriven web`) on the bones, its trajectory on the character's root; the
// face stream's ARKit values on the expressions (the built-in head's morph
// targets, a VRM's "perfect sync" expressions) or, for a VRM without them,
// the VRM 0.x presets the bridge computes (the table `--blend_names=vrm0`
// sends); its head rotation on the head bone, its gaze on the eyes.
import * as THREE from 'three';
import { GLTFLoader } from './three/addons/loaders/GLTFLoader.js';
import { VRMLoaderPlugin, VRMUtils } from './three-vrm/three-vrm.module.js';
import { ARKIT, buildCharacter } from './builtin.js';

// three-vrm's names for the VRM 0.x presets (as its VRM 0.x loader renames them).
const PRESET_VRM1 = {
  Blink: 'blink', Blink_L: 'blinkLeft', Blink_R: 'blinkRight', A: 'aa', I: 'ih', U: 'ou', E: 'ee',
  O: 'oh', Joy: 'happy', Angry: 'angry', Sorrow: 'sad', Fun: 'relaxed', LookUp: 'lookUp',
  LookDown: 'lookDown', LookLeft: 'lookLeft', LookRight: 'lookRight',
};
const LOOK_PRESETS = new Set(['LookUp', 'LookDown', 'LookLeft', 'LookRight']);
// VRM humanoid bone names are Unity's with a lower-case first letter.
const vrmBoneName = (unity) => unity[0].toLowerCase() + unity.slice(1);
const FACE_BONES = ['Head'];

// The eyes' gaze from the ARKit look shapes: yaw toward the subject's left
// (+X) and pitch down, radians, per eye [left, right].
function gaze(v) {
  const yawL = 0.5 * (v.EyeLookOutLeft - v.EyeLookInLeft);
  const yawR = 0.5 * (v.EyeLookInRight - v.EyeLookOutRight);
  const pitchL = 0.4 * (v.EyeLookDownLeft - v.EyeLookUpLeft);
  const pitchR = 0.4 * (v.EyeLookDownRight - v.EyeLookUpRight);
  return [[yawL, pitchL], [yawR, pitchR]];
}

export class Character {
  // kind: 'builtin' | 'vrm'. object: what goes in the scene (the root that
  // the trajectory moves).
  constructor(kind, name) {
    this.kind = kind;
    this.name = name;
    this.object = new THREE.Group();
    this.missing = [];  // what the avatar lacks, for the page to say
    this.bodyHead = new THREE.Quaternion();
    this.faceHead = new THREE.Quaternion();
    this.framesApplied = 0;
  }

  // Bound counts for the page's state, given the streams' headers.
  bound(bodyHeader, faceHeader) {
    let bones = 0, expressions = 0;
    if (bodyHeader && bodyHeader.humanoid) bones += bodyHeader.humanoid.filter((n) => this.bone(n)).length;
    if (faceHeader) {
      if (!bodyHeader) bones += FACE_BONES.filter((n) => this.bone(n)).length;
      expressions = this.expressionsBound(faceHeader);
    }
    return { bones, expressions };
  }

  // A body frame: i-th frame of a chunk m under header h.
  applyBody(h, m, i) {
    if (!h.humanoid || !m.bones) return;
    const q = m.bones[i], n = h.humanoid.length;
    for (let b = 0; b < n; ++b) {
      const node = this.bone(h.humanoid[b]);
      if (!node) continue;
      const r = this.convert(new THREE.Quaternion(q[4 * b], q[4 * b + 1], q[4 * b + 2], q[4 * b + 3]));
      if (h.humanoid[b] === 'Head') this.bodyHead.copy(r);
      else node.quaternion.copy(r);
    }
    const k = this.scale(h);
    const hips = this.bone('Hips');
    if (hips) {
      const y = m.hips[i][1] / h.rest[1];
      hips.position.set(this.hipsRest.x, this.hipsRest.y * y, this.hipsRest.z);
    }
    const root = m.root[i];
    this.object.position.set(root[0] * k, root[1] * k, root[2] * k);
    this.object.quaternion.set(root[3], root[4], root[5], root[6]);
    this.applyHead();
  }

  // A face frame: values by name (v), the bridge's presets and head rotation.
  applyFace(h, m, i) {
    const vals = m.values[i];
    const v = {};
    h.names.forEach((n, k) => { v[n] = vals[k]; });
    for (const n of ARKIT) if (!(n in v)) v[n] = 0;
    this.setExpressions(h, v, m.presets ? m.presets[i] : null);
    this.setGaze(gaze(v));
    const q = m.head[i];
    this.faceHead.copy(this.convert(new THREE.Quaternion(q[0], q[1], q[2], q[3])));
    this.applyHead();
  }

  applyHead() {
    const head = this.bone('Head');
    if (head) head.quaternion.copy(this.bodyHead).multiply(this.faceHead);
  }

  convert(q) { return q; }
  update() {}
  // Frees what the character holds on the GPU (it is not shown again).
  dispose() {
    this.object.traverse((o) => {
      if (o.geometry) o.geometry.dispose();
      const mats = Array.isArray(o.material) ? o.material : o.material ? [o.material] : [];
      for (const m of mats) {
        for (const v of Object.values(m)) if (v && v.isTexture) v.dispose();
        m.dispose();
      }
    });
  }
}

// ---- built-in ----
export class BuiltinCharacter extends Character {
  constructor(skeleton) {
    super('builtin', 'built-in');
    this.parts = buildCharacter(skeleton);
    this.object.add(this.parts.root);
    this.hipsRest = this.parts.bones.get('Hips').position.clone();
    this.restHips = this.hipsRest.y;
  }
  bone(unity) { return this.parts.bones.get(unity) || null; }
  scale() { return 1; }  // the built-in is built on the performer's proportions
  expressionsBound(h) { return ARKIT.filter((n) => h.names.includes(n) && n in this.parts.morphs.dictionary).length; }
  setExpressions(h, v) {
    const m = this.parts.morphs;
    for (const n of ARKIT) m.weights[m.dictionary[n]] = Math.max(0, Math.min(1, v[n]));
  }
  update() { this.parts.morphs.apply(); }
  setGaze(g) {
    this.parts.eyes.forEach((e, k) => e.rotation.set(g[k][1], g[k][0], 0, 'YXZ'));
  }
  // Where the camera looks for a portrait.
  headPosition(out) { return this.parts.head.getWorldPosition(out).add(new THREE.Vector3(0, 0.1, 0)); }
}

// ---- VRM ----
export class VrmCharacter extends Character {
  constructor(vrm, name) {
    super('vrm', name);
    this.vrm = vrm;
    this.v0 = vrm.meta && vrm.meta.metaVersion === '0';
    if (this.v0) VRMUtils.rotateVRM0(vrm);
    this.object.add(vrm.scene);
    vrm.scene.updateMatrixWorld(true);
    const hips = vrm.humanoid.getNormalizedBoneNode('hips');
    this.hipsRest = hips.position.clone();
    this.hipsWorld = hips.getWorldPosition(new THREE.Vector3()).y;
    // Expressions by lower-case name: "perfect sync" avatars name theirs as ARKit does.
    this.byLower = new Map();
    const em = vrm.expressionManager;
    if (em) for (const e of em.expressions) this.byLower.set(e.expressionName.toLowerCase(), e.expressionName);
    this.arkit = ARKIT.filter((n) => this.byLower.has(n.toLowerCase()));
    this.lookAt = vrm.lookAt || null;
    if (this.lookAt) this.lookAt.autoUpdate = false;
  }
  bone(unity) { return this.vrm.humanoid.getNormalizedBoneNode(vrmBoneName(unity)); }
  // VRM 0.x faces -Z in its own frame: rotations and positions turned about Y.
  convert(q) { return this.v0 ? q.set(-q.x, q.y, -q.z, q.w) : q; }
  scale(h) { return h.rest && h.rest[1] > 0 ? this.hipsWorld / h.rest[1] : 1; }
  usesArkit() { return this.arkit.length > 0; }
  presetsBound(h) {
    return (h.presets || []).filter((p) => PRESET_VRM1[p] && this.byLower.has(PRESET_VRM1[p].toLowerCase()) &&
                                     !(this.lookAt && LOOK_PRESETS.has(p)));
  }
  expressionsBound(h) {
    return this.usesArkit() ? this.arkit.filter((n) => h.names.includes(n)).length : this.presetsBound(h).length;
  }
  setExpressions(h, v, presets) {
    const em = this.vrm.expressionManager;
    if (!em) return;
    if (this.usesArkit()) {
      for (const n of this.arkit) em.setValue(this.byLower.get(n.toLowerCase()), Math.max(0, Math.min(1, v[n])));
    } else if (presets) {
      h.presets.forEach((p, k) => {
        const name = PRESET_VRM1[p];
        if (!name || !this.byLower.has(name.toLowerCase()) || (this.lookAt && LOOK_PRESETS.has(p))) return;
        em.setValue(this.byLower.get(name.toLowerCase()), presets[k]);
      });
    }
  }
  setGaze(g) {
    if (!this.lookAt) return;
    this.lookAt.yaw = THREE.MathUtils.RAD2DEG * 0.5 * (g[0][0] + g[1][0]);
    this.lookAt.pitch = THREE.MathUtils.RAD2DEG * 0.5 * (g[0][1] + g[1][1]);
  }
  update(dt) { this.vrm.update(dt); }
  headPosition(out) {
    const head = this.vrm.humanoid.getNormalizedBoneNode('head');
    return head.getWorldPosition(out).add(new THREE.Vector3(0, 0.08, 0));
  }
  // What the avatar lacks of what the streams drive (said on the page).
  describeMissing(bodyHeader, faceHeader) {
    const out = [];
    if (bodyHeader && bodyHeader.humanoid) {
      const lack = bodyHeader.humanoid.filter((n) => !this.bone(n));
      if (lack.length) out.push(`no ${lack.join(', ')} bone${lack.length > 1 ? 's' : ''}`);
    }
    if (faceHeader) {
      if (!this.vrm.expressionManager || this.byLower.size === 0) out.push('no expressions');
      else if (!this.usesArkit() && this.presetsBound(faceHeader).length === 0) {
        out.push('no ARKit or VRM preset expressions');
      }
      if (!this.lookAt) out.push('no lookAt (the eyes stay still)');
    }
    return out;
  }
}

// Loads a VRM from an ArrayBuffer (a file the user dropped) or a URL;
// rejects with an Error that says what is wrong.
export async function loadVrm(source, name) {
  const loader = new GLTFLoader();
  loader.register((parser) => new VRMLoaderPlugin(parser));
  let gltf;
  try {
    gltf = typeof source === 'string'
      ? await loader.loadAsync(source)
      : await new Promise((resolve, reject) => loader.parse(source, '', resolve, reject));
  } catch (e) {
    throw new Error(`${name}: not a readable VRM (${(e && e.message) || e})`);
  }
  const vrm = gltf.userData.vrm;
  const ext = (gltf.parser && gltf.parser.json.extensions) || {};
  if (!vrm && (ext.VRMC_vrm || ext.VRM)) {
    throw new Error(`${name}: the VRM has no humanoid (no bones to drive)`);
  }
  if (!vrm) throw new Error(`${name}: a glTF without the VRMC_vrm (or VRM 0.x) extension`);
  if (!vrm.humanoid) throw new Error(`${name}: the VRM has no humanoid`);
  VRMUtils.removeUnnecessaryVertices(gltf.scene);
  vrm.scene.traverse((o) => { o.frustumCulled = false; if (o.isMesh) o.castShadow = true; });
  return new VrmCharacter(vrm, name);
}
