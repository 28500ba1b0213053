// The built-in character: made here, from code, when the user brings no VRM.
// A humanoid in the VRM 1.0 convention (glTF axes: Y up, facing +Z, its left
// at +X; every bone's rest rotation the identity in a T-pose) so that the
// stream's humanoid rotations drive it exactly as they drive a VRM's
// normalized bones. The body is shaded capsules on the bones; the head one
// mesh with a morph target for each of the 52 ARKit shapes the face model
// streams (named as the stream names them: JawOpen, EyeBlinkLeft, ...),
// eyes that turn, a head that turns.
import * as THREE from 'three';

// The 52 ARKit blendshapes (Live Link Face's names and order).
export const ARKIT = [
  'EyeBlinkLeft', 'EyeLookDownLeft', 'EyeLookInLeft', 'EyeLookOutLeft', 'EyeLookUpLeft',
  'EyeSquintLeft', 'EyeWideLeft', 'EyeBlinkRight', 'EyeLookDownRight', 'EyeLookInRight',
  'EyeLookOutRight', 'EyeLookUpRight', 'EyeSquintRight', 'EyeWideRight', 'JawForward', 'JawRight',
  'JawLeft', 'JawOpen', 'MouthClose', 'MouthFunnel', 'MouthPucker', 'MouthRight', 'MouthLeft',
  'MouthSmileLeft', 'MouthSmileRight', 'MouthFrownLeft', 'MouthFrownRight', 'MouthDimpleLeft',
  'MouthDimpleRight', 'MouthStretchLeft', 'MouthStretchRight', 'MouthRollLower', 'MouthRollUpper',
  'MouthShrugLower', 'MouthShrugUpper', 'MouthPressLeft', 'MouthPressRight', 'MouthLowerDownLeft',
  'MouthLowerDownRight', 'MouthUpperUpLeft', 'MouthUpperUpRight', 'BrowDownLeft', 'BrowDownRight',
  'BrowInnerUp', 'BrowOuterUpLeft', 'BrowOuterUpRight', 'CheekPuff', 'CheekSquintLeft',
  'CheekSquintRight', 'NoseSneerLeft', 'NoseSneerRight', 'TongueOut',
];

// A humanoid's T-pose when no body stream gives the performer's (what the
// shipped body's rig has: `undriven web` sends it as the header's "rest").
export const DEFAULT_SKELETON = {
  names: ['Hips', 'Spine', 'Chest', 'Neck', 'Head', 'LeftShoulder', 'LeftUpperArm', 'LeftLowerArm',
          'LeftHand', 'RightShoulder', 'RightUpperArm', 'RightLowerArm', 'RightHand', 'LeftUpperLeg',
          'LeftLowerLeg', 'LeftFoot', 'LeftToes', 'RightUpperLeg', 'RightLowerLeg', 'RightFoot',
          'RightToes'],
  parents: [-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19],
  rest: [0, 0.932, 0, 0, 0.157, 0, 0, 0.09, 0, 0, 0.164, 0, 0, 0.064, 0, 0.052, 0.129, 0, 0.053, 0, 0,
         0.243, 0, 0, 0.223, 0, 0, -0.052, 0.129, 0, -0.053, 0, 0, -0.243, 0, 0, -0.223, 0, 0, 0.064,
         -0.023, 0, 0.02, -0.389, 0.031, 0.003, -0.402, -0.077, 0.009, -0.075, 0.09, -0.064, -0.023, 0,
         -0.02, -0.389, 0.031, -0.003, -0.402, -0.077, -0.009, -0.075, 0.09],
};

const SKIN = [0.93, 0.74, 0.62], LIPS = [0.72, 0.36, 0.37], MOUTH = [0.22, 0.05, 0.07];
const TEETH = [0.95, 0.94, 0.9], BROW = [0.24, 0.15, 0.1], HAIR = [0.17, 0.11, 0.08];
const LASH = [0.12, 0.08, 0.07], TONGUE = [0.82, 0.42, 0.44];

const clamp01 = (v) => Math.max(0, Math.min(1, v));
const smooth = (e0, e1, x) => { const t = clamp01((x - e0) / (e1 - e0)); return t * t * (3 - 2 * t); };

// ---- the head ----
// Head-bone frame (metres): the skull an ellipsoid around C with radii A.
const C = [0, 0.1, 0.0], A = [0.076, 0.1, 0.092];
const MOUTH_Y = C[1] - 0.054, EYE_Y = C[1] + 0.006, EYE_X = 0.031, EYE_R = 0.0122, LID_R = 0.0142;

// z of the skull's front surface at (x, y), before the features.
function skullZ(x, y) {
  const t = clamp01((C[1] - y) / A[1]);
  const ax = A[0] * (1 - 0.28 * t * t), az = A[2] * (1 - 0.08 * t);
  const q = 1 - (x / ax) ** 2 - ((y - C[1]) / A[1]) ** 2;
  return C[2] + az * Math.sqrt(Math.max(0, q));
}
const EYE_Z = skullZ(EYE_X, EYE_Y) - 0.007;
// The mouth's centre in the head bone's frame (tests look there).
export const MOUTH_POINT = [0, MOUTH_Y, skullZ(0, MOUTH_Y)];
// A side's weight for a mouth point at u in [-1, 1] (+1: the subject's left, +X).
const sideOf = (u, s) => smooth(-0.3, 1, s * u);

// The jaw: rotation about the hinge (under the ears) and its shifts.
function jaw(p, w, m) {
  const a = 0.3 * (w.JawOpen || 0) * m;
  const py = C[1] - 0.025, pz = C[2] - 0.02;
  const y = p[1] - py, z = p[2] - pz;
  const ca = Math.cos(a), sa = Math.sin(a);
  return [p[0] + 0.011 * ((w.JawLeft || 0) - (w.JawRight || 0)) * m,
          py + ca * y - sa * z, pz + sa * y + ca * z + 0.008 * (w.JawForward || 0) * m];
}

// A lip's centre line at u and its radius: upper (which = +1) or lower (-1).
function lip(u, w, which) {
  const g = (n) => w[n] || 0;
  const uu = u * u, L = u > 0 ? 1 : 0, R = u < 0 ? 1 : 0;
  const sL = sideOf(u, 1), sR = sideOf(u, -1);
  const hw = 0.025 * (1 - 0.28 * g('MouthFunnel') - 0.4 * g('MouthPucker'));
  let x = u * hw + u * uu * (0.006 * (g('MouthStretchLeft') * L + g('MouthStretchRight') * R) +
                             0.005 * (g('MouthSmileLeft') * L + g('MouthSmileRight') * R) +
                             0.003 * (g('MouthDimpleLeft') * L + g('MouthDimpleRight') * R));
  x += 0.01 * (g('MouthLeft') - g('MouthRight'));
  const corner = uu * uu;
  let y = MOUTH_Y + corner * (0.014 * (g("MouthSmileLeft") * L + g("MouthSmileRight") * R) -
                              0.006 * (g('MouthFrownLeft') * L + g('MouthFrownRight') * R) -
                              0.002 * (g('MouthStretchLeft') * L + g('MouthStretchRight') * R));
  let r, zin = 0;
  if (which > 0) {
    y += 0.0032 + 0.0012 * Math.cos(Math.PI * u) * (1 - uu);
    y += 0.006 * (g('MouthUpperUpLeft') * sL + g('MouthUpperUpRight') * sR) * (1 - 0.5 * uu);
    y += 0.003 * g('MouthShrugUpper') + 0.004 * g('MouthFunnel') * (1 - uu) - 0.002 * g('MouthClose');
    y -= 0.0012 * (g('MouthPressLeft') * sL + g('MouthPressRight') * sR) + 0.002 * g('MouthRollUpper');
    r = (0.003 * Math.sqrt(1 - 0.9 * uu) + 0.0007) * (1 - 0.55 * g('MouthRollUpper'));
    zin = 0.004 * g('MouthRollUpper');
  } else {
    y -= 0.0044;
    y -= 0.007 * (g('MouthLowerDownLeft') * sL + g('MouthLowerDownRight') * sR) * (1 - 0.5 * uu);
    y += 0.004 * g('MouthShrugLower') - 0.004 * g('MouthFunnel') * (1 - uu) + 0.011 * g('MouthClose');
    y += 0.0015 * (g('MouthPressLeft') * sL + g('MouthPressRight') * sR) + 0.002 * g('MouthRollLower');
    r = (0.0039 * Math.sqrt(1 - 0.9 * uu) + 0.0007) * (1 - 0.55 * g('MouthRollLower'));
    zin = 0.004 * g('MouthRollLower');
  }
  r *= 1 - 0.3 * (g('MouthPressLeft') * sL + g('MouthPressRight') * sR);
  let z = skullZ(u * 0.025, MOUTH_Y) + 0.0012 - zin - 0.003 * corner *
          (g('MouthDimpleLeft') * L + g('MouthDimpleRight') * R);
  z += (0.013 * g('MouthPucker') + 0.009 * g('MouthFunnel')) * (1 - 0.6 * uu);
  let p = [x, y, z];
  if (which < 0) p = jaw(p, w, 1);
  else p[1] += 0.0012 * g('JawOpen');
  return { p, r };
}

// A grid of nu x nv points (u, v in [0, 1]), its triangles and colours.
function grid(nu, nv, f, color, closedU = false) {
  return { nu, nv, f, color, closedU };
}

function headParts() {
  const parts = [];
  // Skull: an ellipsoid with a tapered jaw, eye sockets, a jaw that opens
  // and cheeks that puff or rise.
  parts.push(grid(80, 72, (u, v, w) => {
    const phi = 2 * Math.PI * u, th = Math.PI * v;
    let y = C[1] + A[1] * Math.cos(th);
    const t = clamp01((C[1] - y) / A[1]);
    let x = A[0] * (1 - 0.28 * t * t) * Math.sin(th) * Math.sin(phi);
    let z = C[2] + A[2] * (1 - 0.08 * t) * Math.sin(th) * Math.cos(phi);
    for (const s of [1, -1]) {  // the eye sockets
      const d = Math.hypot((x - s * EYE_X) / 1.0, (y - EYE_Y) / 0.8);
      if (z > 0 && d < 0.019) z += (Math.min(z, EYE_Z - 0.004) - z) * smooth(0, 1, 1 - d / 0.019);
    }
    // Under the lips a groove, so that the mouth's inside shows when they part.
    if (z > 0) {
      const g = smooth(0.03, 0.022, Math.abs(x)) * smooth(0.008, 0.004, Math.abs(y - MOUTH_Y));
      z -= 0.006 * g;
    }
    let p = [x, y, z];
    // Below the mouth and in front: the jaw.
    const m = smooth(MOUTH_Y + 0.004, MOUTH_Y - 0.01, y) * smooth(C[2] - 0.03, C[2] + 0.02, z);
    if (m > 0) p = jaw(p, w, m);
    for (const s of [1, -1]) {
      const side = s > 0 ? 'Left' : 'Right';
      const dc = Math.hypot(x - s * 0.046, y - (MOUTH_Y + 0.014), (z - 0.06) * 0.6);
      const puff = 0.011 * (w.CheekPuff || 0) * Math.exp(-(dc * dc) / (2 * 0.017 * 0.017));
      p[0] += puff * s * 0.8; p[2] += puff * 0.6;
      const ds = Math.hypot(x - s * 0.04, y - (EYE_Y - 0.024));
      p[1] += 0.004 * (w[`CheekSquint${side}`] || 0) * Math.exp(-(ds * ds) / (2 * 0.013 * 0.013)) * (z > 0 ? 1 : 0);
      // The smile lifts the cheek a little too.
      p[1] += 0.002 * (w[`MouthSmile${side}`] || 0) * Math.exp(-(dc * dc) / (2 * 0.015 * 0.015));
    }
    return p;
  }, () => SKIN, true));
  // Hair: a cap over the top and back of the skull.
  parts.push(grid(64, 20, (u, v) => {
    const phi = 2 * Math.PI * u;
    const front = 0.5 + 0.5 * Math.cos(phi);  // 1 at the forehead
    const th = v * (Math.PI * (0.64 - 0.34 * front));
    const k = 1.06 - 0.025 * front;
    return [A[0] * k * Math.sin(th) * Math.sin(phi), C[1] + 0.004 + A[1] * k * Math.cos(th),
            C[2] - 0.004 + A[2] * k * Math.sin(th) * Math.cos(phi)];
  }, () => HAIR, true));
  // Ears.
  for (const s of [1, -1]) {
    parts.push(grid(16, 10, (u, v) => {
      const phi = 2 * Math.PI * u, th = Math.PI * v;
      return [s * (A[0] * 0.96 + 0.006 * Math.sin(th) * Math.cos(phi) + 0.004),
              EYE_Y - 0.012 + 0.027 * Math.cos(th), C[2] - 0.012 + 0.015 * Math.sin(th) * Math.sin(phi)];
    }, () => SKIN, true));
  }
  // Nose: a rounded wedge; a sneer lifts its sides.
  parts.push(grid(20, 14, (u, v, w) => {
    const phi = 2 * Math.PI * u, th = Math.PI * v;
    const y0 = EYE_Y - 0.024;
    const x = (0.006 + 0.004 * v) * Math.sin(th) * Math.sin(phi);
    const y = y0 + 0.014 * Math.cos(th);
    const z = skullZ(0, y0) - 0.005 + (0.004 + 0.012 * v) * Math.max(0, Math.sin(th) * Math.cos(phi));
    const low = smooth(y0 + 0.005, y0 - 0.015, y);
    const sL = x > 0 ? 1 : 0, sR = x < 0 ? 1 : 0;
    return [x, y + 0.003 * low * ((w.NoseSneerLeft || 0) * sL + (w.NoseSneerRight || 0) * sR), z];
  }, () => SKIN, true));
  // Brows.
  for (const s of [1, -1]) {
    const side = s > 0 ? 'Left' : 'Right';
    parts.push(grid(18, 8, (u, v, w) => {
      const g = (n) => w[n] || 0;
      let x = s * (0.01 + 0.043 * u);
      let y = EYE_Y + 0.022 + 0.006 * Math.sin(Math.PI * u * 0.9) - 0.002 * u;
      y += -0.006 * g(`BrowDown${side}`) - 0.003 * g(`BrowDown${side}`) * (1 - u);
      x -= s * 0.002 * g(`BrowDown${side}`) * (1 - u);
      y += 0.008 * g('BrowInnerUp') * (1 - u) * (1 - u) + 0.007 * g(`BrowOuterUp${side}`) * u * u;
      const psi = 2 * Math.PI * v, thick = 0.0024 * (1 - 0.5 * u) + 0.0008;
      const z = skullZ(x, y) + 0.0012 + 0.0012 * Math.sin(psi);
      return [x, y + thick * Math.cos(psi), z];
    }, () => BROW, true));
  }
  // Eyelids: shells around each eye, upper and lower, whose edges move.
  for (const s of [1, -1]) {
    const side = s > 0 ? 'Left' : 'Right';
    for (const upper of [true, false]) {
      parts.push(grid(24, 9, (u, v, w) => {
        const g = (n) => w[n] || 0;
        let edge;
        if (upper) {
          edge = 1.1 + 0.52 * g(`EyeBlink${side}`) - 0.28 * g(`EyeWide${side}`) + 0.12 * g(`EyeSquint${side}`) +
                 0.22 * g(`EyeLookDown${side}`) - 0.14 * g(`EyeLookUp${side}`);
        } else {
          edge = 2.06 - 0.43 * g(`EyeBlink${side}`) - 0.24 * g(`EyeSquint${side}`) -
                 0.1 * g(`CheekSquint${side}`) + 0.1 * g(`EyeLookDown${side}`) - 0.08 * g(`EyeLookUp${side}`);
        }
        const start = upper ? 0.25 : 2.75;
        const th = start + v * (edge - start);
        const phi = -1.75 + 3.5 * u;
        const r = LID_R + (v > 0.85 && upper ? 0.0006 : 0);
        return [s * EYE_X + r * Math.sin(th) * Math.sin(phi), EYE_Y + r * Math.cos(th), EYE_Z + r * Math.sin(th) * Math.cos(phi)];
      }, (u, v) => (upper && v > 0.8 ? LASH : SKIN)));
    }
  }
  // Mouth: the lips (tubes along their centre lines), the inside between
  // them, teeth and tongue.
  for (const which of [1, -1]) {
    parts.push(grid(40, 12, (u, v, w) => {
      const { p, r } = lip(2 * u - 1, w, which);
      const psi = 2 * Math.PI * v;
      return [p[0], p[1] + r * Math.cos(psi), p[2] + r * 0.75 * Math.sin(psi)];
    }, () => LIPS, false));
  }
  parts.push(grid(40, 8, (u, v, w) => {
    const uu = 2 * u - 1;
    const a = lip(uu, w, 1), b = lip(uu, w, -1);
    const ya = a.p[1] - 0.5 * a.r, yb = b.p[1] + 0.5 * b.r;
    const z = (1 - v) * a.p[2] + v * b.p[2] - 0.0012 - 0.001 * Math.sin(Math.PI * v);
    return [(1 - v) * a.p[0] + v * b.p[0], (1 - v) * ya + v * yb, z];
  }, () => MOUTH));
  for (const which of [1, -1]) {  // teeth: a band behind each lip
    parts.push(grid(24, 4, (u, v, w) => {
      const uu = 1.3 * u - 0.65;
      const { p, r } = lip(uu, w, which);
      return [p[0] * 0.95, p[1] - which * (r * 0.3 + 0.0032 * v), p[2] - 0.0008 - 0.004 * uu * uu];
    }, () => TEETH));
  }
  parts.push(grid(16, 10, (u, v, w) => {
    const phi = 2 * Math.PI * u, th = Math.PI * v;
    const out = w.TongueOut || 0;
    let p = [0.014 * Math.sin(th) * Math.sin(phi), MOUTH_Y - 0.007 + 0.004 * Math.cos(th) - 0.003 * out,
             skullZ(0, MOUTH_Y) - 0.02 + 0.02 * Math.sin(th) * Math.cos(phi) + 0.026 * out];
    p = jaw(p, w, 1);
    return p;
  }, () => TONGUE, true));
  return parts;
}

// Positions of every part at weights w, concatenated.
function evaluate(parts, w) {
  let n = 0;
  for (const g of parts) n += g.nu * g.nv;
  const out = new Float32Array(3 * n);
  let i = 0;
  for (const g of parts) {
    for (let b = 0; b < g.nv; ++b) {
      for (let a = 0; a < g.nu; ++a) {
        const p = g.f(g.closedU ? a / g.nu : a / (g.nu - 1), b / (g.nv - 1), w);
        out[i++] = p[0]; out[i++] = p[1]; out[i++] = p[2];
      }
    }
  }
  return out;
}

function headGeometry() {
  const parts = headParts();
  const index = [], colors = [];
  let base = 0;
  for (const g of parts) {
    for (let b = 0; b < g.nv; ++b) {
      for (let a = 0; a < g.nu; ++a) {
        colors.push(...g.color(g.closedU ? a / g.nu : a / (g.nu - 1), b / (g.nv - 1)));
      }
    }
    const cols = g.closedU ? g.nu : g.nu - 1;
    for (let b = 0; b + 1 < g.nv; ++b) {
      for (let a = 0; a < cols; ++a) {
        const a1 = (a + 1) % g.nu;
        const i00 = base + b * g.nu + a, i10 = base + b * g.nu + a1;
        const i01 = i00 + g.nu, i11 = i10 + g.nu;
        index.push(i00, i01, i10, i10, i01, i11);
      }
    }
    base += g.nu * g.nv;
  }
  const geom = new THREE.BufferGeometry();
  const neutral = evaluate(parts, {});
  geom.setAttribute('position', new THREE.BufferAttribute(neutral, 3));
  geom.setAttribute('color', new THREE.Float32BufferAttribute(colors, 3));
  geom.setIndex(index);
  geom.computeVertexNormals();
  // One morph target per ARKit shape: the difference its full weight makes,
  // to positions and normals, kept sparse (the vertices it moves). They are
  // blended here on the CPU (FaceMorphs.apply), not in the vertex shader:
  // 52 targets on every vertex is what a software renderer (SwiftShader, a
  // headless box) cannot draw at the stream's rate.
  const normal0 = geom.getAttribute('normal').array;
  const scratch = new THREE.BufferGeometry();
  scratch.setIndex(index);
  const targets = [];
  for (const name of ARKIT) {
    const p = evaluate(parts, { [name]: 1 });
    scratch.setAttribute('position', new THREE.BufferAttribute(p, 3));
    scratch.computeVertexNormals();
    const nrm = scratch.getAttribute('normal').array;
    const at = [], dp = [], dn = [];
    for (let v = 0; v < p.length / 3; ++v) {
      let moved = false;
      for (let k = 0; k < 3; ++k) {
        if (Math.abs(p[3 * v + k] - neutral[3 * v + k]) > 1e-7 || Math.abs(nrm[3 * v + k] - normal0[3 * v + k]) > 1e-5) moved = true;
      }
      if (!moved) continue;
      at.push(v);
      for (let k = 0; k < 3; ++k) { dp.push(p[3 * v + k] - neutral[3 * v + k]); dn.push(nrm[3 * v + k] - normal0[3 * v + k]); }
    }
    targets.push({ name, at: Int32Array.from(at), dp: Float32Array.from(dp), dn: Float32Array.from(dn) });
  }
  return { geom, targets, neutral: neutral.slice(), normal0: Float32Array.from(normal0) };
}

// The head's morph targets, by ARKit name, and their blend.
export class FaceMorphs {
  constructor({ geom, targets, neutral, normal0 }) {
    this.geom = geom;
    this.targets = targets;
    this.neutral = neutral;
    this.normal0 = normal0;
    this.dictionary = Object.fromEntries(targets.map((t, i) => [t.name, i]));
    this.weights = new Float32Array(targets.length);
    this.applied = new Float32Array(targets.length).fill(-1);
  }
  // Positions and normals = neutral + sum of weight x delta; only when a
  // weight changed.
  apply() {
    let changed = false;
    for (let i = 0; i < this.weights.length; ++i) if (this.weights[i] !== this.applied[i]) changed = true;
    if (!changed) return;
    const pos = this.geom.getAttribute('position'), nrm = this.geom.getAttribute('normal');
    pos.array.set(this.neutral);
    nrm.array.set(this.normal0);
    this.targets.forEach((t, i) => {
      const w = this.weights[i];
      this.applied[i] = w;
      if (w === 0) return;
      for (let j = 0; j < t.at.length; ++j) {
        const v = 3 * t.at[j];
        for (let k = 0; k < 3; ++k) {
          pos.array[v + k] += w * t.dp[3 * j + k];
          nrm.array[v + k] += w * t.dn[3 * j + k];
        }
      }
    });
    pos.needsUpdate = true;
    nrm.needsUpdate = true;
  }
}

function eye(side) {
  const g = new THREE.Group();
  g.position.set(side * EYE_X, EYE_Y, EYE_Z);
  const white = new THREE.Mesh(new THREE.SphereGeometry(EYE_R, 24, 16),
                               new THREE.MeshPhongMaterial({ color: 0xf4f1ec, shininess: 60 }));
  const iris = new THREE.Mesh(new THREE.SphereGeometry(EYE_R * 1.006, 24, 6, 0, 2 * Math.PI, 0, 0.5),
                              new THREE.MeshPhongMaterial({ color: 0x4a6a8a, shininess: 80 }));
  const pupil = new THREE.Mesh(new THREE.SphereGeometry(EYE_R * 1.012, 16, 4, 0, 2 * Math.PI, 0, 0.22),
                               new THREE.MeshPhongMaterial({ color: 0x0a0a0c, shininess: 80 }));
  iris.rotation.x = pupil.rotation.x = Math.PI / 2;  // the caps face +Z
  g.add(white, iris, pupil);
  return g;
}

// ---- the body ----
const SHIRT = 0x4a6fa5, PANTS = 0x2f3542, SHOES = 0x1e1e22, SKIN_HEX = 0xeebd9f;

function material(color) {
  return new THREE.MeshLambertMaterial({ color });
}

// A capsule from the origin to `to` (a Vector3), radius r.
function limb(to, r, color) {
  const len = to.length();
  const geom = new THREE.CapsuleGeometry(r, Math.max(1e-4, len), 6, 16);
  geom.translate(0, len / 2, 0);
  const mesh = new THREE.Mesh(geom, material(color));
  mesh.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), to.clone().normalize());
  mesh.castShadow = true;
  return mesh;
}

function blob(center, radii, color) {
  const mesh = new THREE.Mesh(new THREE.SphereGeometry(1, 32, 20), material(color));
  mesh.position.copy(center);
  mesh.scale.set(...radii);
  mesh.castShadow = true;
  return mesh;
}

// What a bone's segment to its child looks like: radius and colour (none:
// another shape covers it).
const SEGMENT = {
  Hips: { Spine: [0.1, SHIRT] },
  Spine: { Chest: [0.11, SHIRT] },
  Neck: { Head: [0.042, SKIN_HEX] },
  LeftShoulder: { LeftUpperArm: [0.05, SHIRT] }, RightShoulder: { RightUpperArm: [0.05, SHIRT] },
  LeftUpperArm: { LeftLowerArm: [0.046, SHIRT] }, RightUpperArm: { RightLowerArm: [0.046, SHIRT] },
  LeftLowerArm: { LeftHand: [0.036, SKIN_HEX] }, RightLowerArm: { RightHand: [0.036, SKIN_HEX] },
  LeftUpperLeg: { LeftLowerLeg: [0.072, PANTS] }, RightUpperLeg: { RightLowerLeg: [0.072, PANTS] },
  LeftLowerLeg: { LeftFoot: [0.055, PANTS] }, RightLowerLeg: { RightFoot: [0.055, PANTS] },
  LeftFoot: { LeftToes: [0.042, SHOES] }, RightFoot: { RightToes: [0.042, SHOES] },
};

// The character: {root, bones: Map(name -> Object3D), head, face (the head
// mesh), eyes: [left, right], morphs (FaceMorphs: the 52 targets by name), hipsRest}.
export function buildCharacter(skeleton = DEFAULT_SKELETON) {
  const root = new THREE.Group();
  const bones = new Map();
  const nodes = skeleton.names.map((name, i) => {
    const o = new THREE.Object3D();
    o.name = name;
    o.position.set(skeleton.rest[3 * i], skeleton.rest[3 * i + 1], skeleton.rest[3 * i + 2]);
    bones.set(name, o);
    return o;
  });
  nodes.forEach((o, i) => (skeleton.parents[i] < 0 ? root : nodes[skeleton.parents[i]]).add(o));
  const child = (name) => skeleton.names.filter((n, i) => skeleton.parents[i] >= 0 &&
                                                  skeleton.names[skeleton.parents[i]] === name);
  for (const [name, o] of bones) {
    for (const c of child(name)) {
      const seg = SEGMENT[name] && SEGMENT[name][c];
      if (seg) o.add(limb(bones.get(c).position, seg[0], seg[1]));
    }
  }
  const get = (n) => bones.get(n);
  // Pelvis and chest as rounded volumes; hands and toes as short capsules.
  if (get('Hips')) get('Hips').add(blob(new THREE.Vector3(0, -0.01, 0), [0.155, 0.11, 0.11], PANTS));
  if (get('Chest') && get('Neck')) {
    const up = get('Neck').position;
    get('Chest').add(blob(up.clone().multiplyScalar(0.4), [0.15, 0.135, 0.1], SHIRT));
  }
  for (const s of ['Left', 'Right']) {
    const hand = get(`${s}Hand`);
    if (hand) {
      const dir = hand.position.clone().normalize().multiplyScalar(0.14);
      const m = limb(dir, 0.03, SKIN_HEX);
      m.scale.set(1.25, 1, 0.65);
      hand.add(m);
    }
    const toes = get(`${s}Toes`);
    if (toes) toes.add(limb(new THREE.Vector3(0, -0.005, 0.05), 0.035, SHOES));
  }
  // The head: skull, face and eyes on the Head bone.
  const head = get('Head');
  const morphs = new FaceMorphs(headGeometry());
  morphs.geom.getAttribute('position').setUsage(THREE.DynamicDrawUsage);
  morphs.geom.getAttribute('normal').setUsage(THREE.DynamicDrawUsage);
  const face = new THREE.Mesh(morphs.geom, new THREE.MeshLambertMaterial({ vertexColors: true }));
  face.castShadow = true;
  face.name = 'builtin-face';
  head.add(face);
  const eyes = [eye(1), eye(-1)];
  head.add(...eyes);
  return { root, bones, head, face, eyes, morphs, hipsRest: get('Hips').position.y };
}

// A standing pose for a character no body stream drives: arms down.
export function stand(bones, convert = (q) => q) {
  const z = new THREE.Vector3(0, 0, 1), x = new THREE.Vector3(1, 0, 0);
  for (const [name, angle] of [['LeftUpperArm', -1.25], ['RightUpperArm', 1.25]]) {
    const b = bones(name);
    if (b) b.quaternion.copy(convert(new THREE.Quaternion().setFromAxisAngle(z, angle).multiply(new THREE.Quaternion().setFromAxisAngle(x, 0.08))));
  }
  for (const [name, angle] of [['LeftLowerArm', -0.12], ['RightLowerArm', 0.12]]) {
    const b = bones(name);
    if (b) b.quaternion.copy(convert(new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 1, 0), angle)));
  }
}
