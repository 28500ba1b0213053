// Writes small VRM avatars for the page's tests: a glTF binary (GLB) whose
// JSON carries the VRMC_vrm (VRM 1.0) or VRM (0.x) extension, made here so
// that no one else's avatar ships with the tests.
//   makeVrm({ version: '1.0' | '0.0', omit: ['LeftToes', ...],
//             expressions: true, arkit: false, humanoid: true, eyes: false }) -> Buffer
// The avatar: a T-posed humanoid (the bones a VRM names, at a 1.6 m
// figure's offsets), a box on every bone, and a face mesh on the head with
// morph targets bound to the presets "aa" and "blink" (VRM 1.0 names; VRM
// 0.x "a" and "blink") or, with arkit, to the ARKit names JawOpen and
// EyeBlinkLeft ("perfect sync"); with eyes, eye bones and a bone lookAt.

// Unity's bone names, their parents and T-pose offsets (metres, VRM 1.0
// axes: Y up, facing +Z, the avatar's left +X).
const BONES = [
  ['Hips', null, [0, 0.9, 0]], ['Spine', 'Hips', [0, 0.12, 0]], ['Chest', 'Spine', [0, 0.12, 0]],
  ['Neck', 'Chest', [0, 0.2, 0]], ['Head', 'Neck', [0, 0.08, 0]],
  ['LeftShoulder', 'Chest', [0.04, 0.16, 0]], ['LeftUpperArm', 'LeftShoulder', [0.08, 0, 0]],
  ['LeftLowerArm', 'LeftUpperArm', [0.25, 0, 0]], ['LeftHand', 'LeftLowerArm', [0.22, 0, 0]],
  ['RightShoulder', 'Chest', [-0.04, 0.16, 0]], ['RightUpperArm', 'RightShoulder', [-0.08, 0, 0]],
  ['RightLowerArm', 'RightUpperArm', [-0.25, 0, 0]], ['RightHand', 'RightLowerArm', [-0.22, 0, 0]],
  ['LeftUpperLeg', 'Hips', [0.08, -0.04, 0]], ['LeftLowerLeg', 'LeftUpperLeg', [0, -0.4, 0]],
  ['LeftFoot', 'LeftLowerLeg', [0, -0.4, 0]], ['LeftToes', 'LeftFoot', [0, -0.05, 0.1]],
  ['RightUpperLeg', 'Hips', [-0.08, -0.04, 0]], ['RightLowerLeg', 'RightUpperLeg', [0, -0.4, 0]],
  ['RightFoot', 'RightLowerLeg', [0, -0.4, 0]], ['RightToes', 'RightFoot', [0, -0.05, 0.1]],
  ['LeftEye', 'Head', [0.03, 0.07, 0.07]], ['RightEye', 'Head', [-0.03, 0.07, 0.07]],
];
const lower = (n) => n[0].toLowerCase() + n.slice(1);

function box(half) {
  const [x, y, z] = half;
  const p = [];
  for (const sx of [-1, 1]) for (const sy of [-1, 1]) for (const sz of [-1, 1]) p.push(sx * x, sy * y, sz * z);
  const idx = [0, 1, 3, 0, 3, 2, 4, 6, 7, 4, 7, 5, 0, 4, 5, 0, 5, 1, 2, 3, 7, 2, 7, 6, 0, 2, 6, 0, 6, 4,
               1, 5, 7, 1, 7, 3];
  return { positions: p, indices: idx };
}

export function makeVrm({ version = '1.0', omit = [], expressions = true, arkit = false, humanoid = true,
                          eyes = false } = {}) {
  const v0 = version.startsWith('0');
  const chunks = [];  // binary pieces, each 4-byte aligned
  let offset = 0;
  const bufferViews = [], accessors = [];
  function addData(array, target, type, componentType) {
    const bytes = Buffer.from(array.buffer, array.byteOffset, array.byteLength);
    const pad = (4 - (bytes.length % 4)) % 4;
    chunks.push(bytes, Buffer.alloc(pad));
    bufferViews.push({ buffer: 0, byteOffset: offset, byteLength: bytes.length, ...(target ? { target } : {}) });
    offset += bytes.length + pad;
    const acc = { bufferView: bufferViews.length - 1, componentType, count: array.length / (type === 'VEC3' ? 3 : 1), type };
    if (type === 'VEC3') {
      const min = [Infinity, Infinity, Infinity], max = [-Infinity, -Infinity, -Infinity];
      for (let i = 0; i < array.length; ++i) { min[i % 3] = Math.min(min[i % 3], array[i]); max[i % 3] = Math.max(max[i % 3], array[i]); }
      Object.assign(acc, { min, max });
    }
    accessors.push(acc);
    return accessors.length - 1;
  }
  const meshes = [];
  function addBox(half, centre, morphs = []) {
    const b = box(half);
    const pos = new Float32Array(b.positions.map((v, i) => v + centre[i % 3]));
    const prim = {
      attributes: { POSITION: addData(pos, 34962, 'VEC3', 5126) },
      indices: addData(new Uint16Array(b.indices), 34963, 'SCALAR', 5123), material: 0,
    };
    if (morphs.length) {
      prim.targets = morphs.map((m) => ({ POSITION: addData(new Float32Array(m(b.positions)), null, 'VEC3', 5126) }));
    }
    meshes.push({ primitives: [prim], ...(morphs.length ? { weights: morphs.map(() => 0) } : {}) });
    return meshes.length - 1;
  }
  const nodes = [];
  const nodeOf = {};
  // VRM 0.x avatars face -Z: the same figure turned about Y.
  const turn = (p) => (v0 ? [-p[0], p[1], -p[2]] : p);
  if (!eyes) omit = [...omit, 'LeftEye', 'RightEye'];
  for (const [name, parent, off] of BONES) {
    if (omit.includes(name)) continue;
    let up = parent;
    const at = [...off];
    while (up && omit.includes(up)) {  // hang it on the nearest bone kept
      const pb = BONES.find((b) => b[0] === up);
      at[0] += pb[2][0]; at[1] += pb[2][1]; at[2] += pb[2][2];
      up = pb[1];
    }
    nodes.push({ name, translation: turn(at), children: [] });
    nodeOf[name] = nodes.length - 1;
    if (up) nodes[nodeOf[up]].children.push(nodes.length - 1);
  }
  for (const [name, , off] of BONES) {  // a box along each bone, as a child node
    if (!(name in nodeOf)) continue;
    const kid = BONES.find((b) => b[1] === name && b[0] in nodeOf);
    const d = kid ? kid[2] : [0, 0.05, 0];
    const half = d.map((v) => Math.max(0.03, Math.abs(v) / 2));
    const m = addBox(half, turn(d.map((v) => v / 2)));
    nodes.push({ name: `${name}_mesh`, mesh: m });
    nodes[nodeOf[name]].children.push(nodes.length - 1);
    void off;
  }
  // The face: a box whose morph targets open a "mouth" and shut an "eye".
  let faceNode = -1, faceMesh = -1;
  if (expressions && 'Head' in nodeOf) {
    const grow = (dy) => (p) => p.map((v, i) => (i % 3 === 1 && v < 0 ? dy : 0));
    faceMesh = addBox([0.08, 0.1, 0.09], [0, 0.1, 0], [grow(-0.08), grow(0.05)]);
    nodes.push({ name: 'Face', mesh: faceMesh });
    faceNode = nodes.length - 1;
    nodes[nodeOf.Head].children.push(faceNode);
  }
  for (const n of nodes) if (n.children && !n.children.length) delete n.children;
  const json = {
    asset: { version: '2.0', generator: 'undriven tests/web/make_vrm.mjs' },
    scene: 0, scenes: [{ nodes: [nodeOf.Hips] }], nodes, meshes, accessors, bufferViews,
    materials: [{ pbrMetallicRoughness: { baseColorFactor: [0.8, 0.6, 0.5, 1], metallicFactor: 0 } }],
    buffers: [{ byteLength: offset }],
  };
  const bones = Object.keys(nodeOf);
  const names = arkit ? ['JawOpen', 'EyeBlinkLeft'] : null;
  if (!v0) {
    const expr = {};
    if (faceNode >= 0) {
      const bind = (i) => ({ morphTargetBinds: [{ node: faceNode, index: i, weight: 1 }] });
      if (arkit) expr.custom = { [names[0]]: bind(0), [names[1]]: bind(1) };
      else expr.preset = { aa: bind(0), blink: bind(1) };
    }
    json.extensionsUsed = ['VRMC_vrm'];
    json.extensions = { VRMC_vrm: {
      specVersion: '1.0',
      meta: { name: 'undriven test avatar', version: '1', authors: ['undriven tests'],
              licenseUrl: 'https://vrm.dev/licenses/1.0/', avatarPermission: 'everyone',
              commercialUsage: 'corporation', allowRedistribution: true, modification: 'allowModificationRedistribution' },
      humanoid: { humanBones: Object.fromEntries(bones.map((b) => [lower(b), { node: nodeOf[b] }])) },
      expressions: expr,
    } };
    if (!humanoid) delete json.extensions.VRMC_vrm.humanoid;
    if (eyes) {  // the eyes turn through their bones, up to 30 degrees
      const range = { inputMaxValue: 90, outputScale: 30 };
      json.extensions.VRMC_vrm.lookAt = {
        offsetFromHeadBone: [0, 0.07, 0.07], type: 'bone', rangeMapHorizontalInner: range,
        rangeMapHorizontalOuter: range, rangeMapVerticalDown: range, rangeMapVerticalUp: range };
    }
  } else {
    const groups = [];
    if (faceMesh >= 0) {
      const bind = (i) => [{ mesh: faceMesh, index: i, weight: 100 }];
      if (arkit) groups.push({ name: names[0], presetName: 'unknown', binds: bind(0) }, { name: names[1], presetName: 'unknown', binds: bind(1) });
      else groups.push({ name: 'A', presetName: 'a', binds: bind(0) }, { name: 'Blink', presetName: 'blink', binds: bind(1) });
    }
    json.extensionsUsed = ['VRM'];
    json.extensions = { VRM: {
      specVersion: '0.0', exporterVersion: 'undriven-tests',
      meta: { title: 'undriven test avatar', version: '1', author: 'undriven tests', allowedUserName: 'Everyone',
              licenseName: 'CC0' },
      humanoid: { humanBones: bones.map((b) => ({ bone: lower(b), node: nodeOf[b], useDefaultValues: true })) },
      blendShapeMaster: { blendShapeGroups: groups },
    } };
  }
  const bin = Buffer.concat(chunks);
  let text = Buffer.from(JSON.stringify(json));
  text = Buffer.concat([text, Buffer.alloc((4 - (text.length % 4)) % 4, 0x20)]);
  const header = Buffer.alloc(12), jh = Buffer.alloc(8), bh = Buffer.alloc(8);
  header.write('glTF', 0); header.writeUInt32LE(2, 4);
  header.writeUInt32LE(12 + 8 + text.length + 8 + bin.length, 8);
  jh.writeUInt32LE(text.length, 0); jh.write('JSON', 4);
  bh.writeUInt32LE(bin.length, 0); bh.write('BIN\0', 4);
  return Buffer.concat([header, jh, text, bh, bin]);
}

// node make_vrm.mjs DIR: the tests' avatars, written into DIR.
import { mkdirSync, writeFileSync } from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
if (process.argv[1] && path.resolve(process.argv[1]) === fileURLToPath(import.meta.url)) {
  const dir = process.argv[2];
  mkdirSync(path.join(dir, 'more'), { recursive: true });
  writeFileSync(path.join(dir, 'toeless.vrm'), makeVrm({ omit: ['LeftToes', 'RightToes'] }));
  writeFileSync(path.join(dir, 'more', 'old.vrm'), makeVrm({ version: '0.0' }));
  writeFileSync(path.join(dir, 'more', 'sync.vrm'), makeVrm({ arkit: true, eyes: true }));
  writeFileSync(path.join(dir, 'broken.vrm'), Buffer.from('glTF but not really: a broken avatar'));
  writeFileSync(path.join(dir, 'headless.vrm'), makeVrm({ omit: ['Head'] }));
  writeFileSync(path.join(dir, 'shapeless.vrm'), makeVrm({ humanoid: false }));
}
