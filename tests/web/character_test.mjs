// The page's character in headless Chromium (WebGL through SwiftShader):
// the built-in character and VRM avatars (1.0 and 0.x, made by
// make_vrm.mjs) driven by a body and a face session, checked as a user
// would: what binds, that the pose is the stream's, that expressions
// follow the face, that a broken avatar is said and changes nothing.
//   node character_test.mjs BASE_URL VRM_DIR MAP_FILE OUT_DIR
// BASE_URL is a bridge started with --avatar=VRM_DIR/toeless.vrm and
// --avatar_dir=VRM_DIR/more. Writes screenshots into OUT_DIR for
// web_test.py to decode, and prints one JSON line of what it saw; exits
// non-zero on the first failure.
import { readFileSync } from 'node:fs';
import { createRequire } from 'node:module';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, '../../client/web/package.json'));
const { chromium } = require('playwright-core');

const [base, vrmDir, mapFile, out] = process.argv.slice(2);
const fail = (what) => { console.error(`character_test: ${what}`); process.exit(1); };
// The rig joint of each humanoid bone, from the bridge's mapping file.
const rigJoint = Object.fromEntries(readFileSync(mapFile, 'utf8').split('\n')
  .map((l) => l.replace(/#.*/, '').trim().split(/\s+/)).filter((w) => w[0] === 'bone').map((w) => [w[1], w[2]]));

const browser = await chromium.launch({
  executablePath: '/usr/bin/chromium', headless: true,
  args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--disable-quic',
         '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
const seen = {};
try {
  const page = await browser.newPage({ viewport: { width: 1200, height: 680 } });
  const logs = [];
  page.on('console', (m) => logs.push(m.text()));
  page.on('pageerror', (e) => logs.push(`pageerror: ${e.message}`));
  const pageState = () => page.evaluate(() => JSON.parse(document.body.dataset.state || '{}'));
  const waitState = async (pred, arg, what, timeout = 20000) => {
    try {
      await page.waitForFunction(([p, a]) => {
        const s = JSON.parse(document.body.dataset.state || '{}');
        return new Function('s', 'a', `return (${p})(s, a)`)(s, a);
      }, [pred.toString(), arg], { timeout });
    } catch (e) {
      fail(`${what}: ${JSON.stringify(await pageState().catch(() => null))} ${logs.slice(-5).join(' | ')}`);
    }
  };

  // 1. Body and face, two sessions, one character: the bridge's --avatar
  //    loads at start; it lacks the toes and says so.
  await page.goto(`${base}/?model=body,face&mode=random&seed=3`);
  await waitState((s) => s.character === 'vrm' && s.frames_applied > 30, null, 'the --avatar VRM never loaded and moved');
  let st = await pageState();
  seen.avatar = st;
  if (st.name !== 'toeless.vrm') fail(`loaded ${st.name}, not --avatar's toeless.vrm`);
  if (st.bones_bound !== 19) fail(`toeless.vrm binds ${st.bones_bound} of the body's 21 bones, not 19`);
  if (st.expressions_bound !== 2) fail(`toeless.vrm binds ${st.expressions_bound} expressions, not its 2 presets`);
  if (!st.missing.some((m) => /LeftToes, RightToes/.test(m))) fail(`the missing toes are not said: ${st.missing}`);
  const menu = await page.evaluate(() => [...document.getElementById('avatars').options].map((o) => o.value));
  if (JSON.stringify(menu) !== JSON.stringify(['-', 'toeless.vrm', 'old.vrm', 'sync.vrm'])) fail(`avatar menu: ${menu}`);

  // The VRM's presets follow the face: A is JawOpen (the vrm0 table).
  const drive = (names, values, hold) => page.evaluate(([n, v, h]) => {
    const f = window.undriven.sessions.find((x) => x.header.kind === 'face');
    f.send(`channels ${h} ${((f.seq + 3) / f.header.fps).toFixed(4)} 0.0333 ${n.join(',')} ${v.join(' ')}`);
  }, [names, values, hold]);
  const exprValue = (name) => page.evaluate((n) => window.undrivenPage.character.vrm.expressionManager.getValue(n), name);
  await drive(['JawOpen', 'MouthClose'], [0.9, 0], 30);
  await page.waitForFunction(() => {
    const c = window.undrivenPage.character;
    return c.vrm && Math.abs(c.vrm.expressionManager.getValue('aa') - 0.9) < 0.02;
  }, null, { timeout: 10000 }).catch(async () => fail(`aa never followed JawOpen 0.9: ${await exprValue('aa')}`));
  seen.aa = await exprValue('aa');

  // 2. The built-in character: every bone, the 52 ARKit shapes.
  await page.click('#builtin');
  await waitState((s) => s.character === 'builtin', null, 'the built-in button');
  st = await pageState();
  if (st.bones_bound !== 21 || st.expressions_bound !== 52) fail(`built-in binds ${JSON.stringify(st)}`);
  // Its pose is the stream's: after the retargeting, every pair of joints
  // is as far apart as the rig's forward kinematics put them, on the same
  // side (no mirror), feet at the rig's height above the floor.
  const pose = await page.evaluate((map) => {
    const s = window.undriven.sessions.find((x) => x.header.kind === 'body');
    const h = s.header, m = s.chunk, i = m.tokens.length - 1, c = window.undrivenPage.character;
    c.applyBody(h, m, i);
    c.object.updateMatrixWorld(true);
    const names = h.humanoid;
    const ours = names.map((n) => c.bone(n).getWorldPosition(new c.object.position.constructor()).toArray());
    const rig = names.map((n) => { const j = h.joints.indexOf(map[n]); return m.positions[i].slice(3 * j, 3 * j + 3).map((v) => v / 100); });
    return { names, ours, rig, root: c.object.position.toArray() };
  }, rigJoint);
  const sub = (a, b) => a.map((v, k) => v - b[k]);
  const det = (a, b, c) => a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) + a[2] * (b[0] * c[1] - b[1] * c[0]);
  let worst = 0;
  for (let a = 0; a < pose.names.length; ++a) {
    for (let b = a + 1; b < pose.names.length; ++b) {
      const d1 = Math.hypot(...sub(pose.ours[a], pose.ours[b])), d2 = Math.hypot(...sub(pose.rig[a], pose.rig[b]));
      worst = Math.max(worst, Math.abs(d1 - d2));
    }
  }
  if (worst > 0.002) fail(`the built-in's joints are up to ${worst} m off the rig's distances`);
  const ix = (n) => pose.names.indexOf(n);
  for (const [x, y, z] of [['LeftHand', 'RightHand', 'Head'], ['LeftFoot', 'RightFoot', 'Head'], ['LeftUpperArm', 'Head', 'LeftFoot']]) {
    const o = pose.ours[ix('Hips')], r = pose.rig[ix('Hips')];
    const s1 = det(sub(pose.ours[ix(x)], o), sub(pose.ours[ix(y)], o), sub(pose.ours[ix(z)], o));
    const s2 = det(sub(pose.rig[ix(x)], r), sub(pose.rig[ix(y)], r), sub(pose.rig[ix(z)], r));
    if (Math.sign(s1) !== Math.sign(s2)) fail(`the built-in is mirrored (${x}, ${y}, ${z}: ${s1} vs ${s2})`);
  }
  for (const f of ['LeftToes', 'RightToes', 'LeftFoot', 'RightFoot']) {
    const dy = pose.ours[ix(f)][1] - pose.rig[ix(f)][1];
    if (Math.abs(dy) > 0.002) fail(`${f} is ${dy} m off the rig's height above the floor`);
  }
  seen.pose_max_distance_error_m = worst;

  // 3. A VRM 0.x (the file picker) and a 1.0 avatar take the same pose as
  //    the built-in: each bone points the same way from the hips.
  const directions = (frozen) => page.evaluate((f) => {
    const s = window.undriven.sessions.find((x) => x.header.kind === 'body');
    const c = window.undrivenPage.character;
    const m = f || s.chunk;
    c.applyBody(s.header, m, m.tokens.length - 1);
    c.object.updateMatrixWorld(true);
    const V = c.object.position.constructor;
    const hips = c.object.worldToLocal(c.bone('Hips').getWorldPosition(new V()));
    const out = {};
    for (const n of ['LeftHand', 'RightHand', 'Head', 'LeftFoot', 'RightFoot', 'LeftLowerArm']) {
      out[n] = c.object.worldToLocal(c.bone(n).getWorldPosition(new V())).sub(hips).normalize().toArray();
    }
    window.__frozen = m;
    return out;
  }, frozen);
  const dirBuiltin = await directions(null);
  const frozen = await page.evaluate(() => window.__frozen);
  await page.setInputFiles('#vrm', { name: 'old.vrm', mimeType: 'model/gltf-binary', buffer: readFileSync(path.join(vrmDir, 'more', 'old.vrm')) });
  await waitState((s) => s.name === 'old.vrm', null, 'the VRM 0.x from the file picker never loaded');
  st = await pageState();
  if (st.bones_bound !== 21 || st.expressions_bound !== 2) fail(`old.vrm (VRM 0.x) binds ${JSON.stringify(st)}`);
  const dirV0 = await directions(frozen);
  await page.selectOption('#avatars', 'toeless.vrm');
  await waitState((s) => s.name === 'toeless.vrm', null, 'the avatar menu');
  const dirV1 = await directions(frozen);
  const angle = (a, b) => Math.acos(Math.max(-1, Math.min(1, a[0] * b[0] + a[1] * b[1] + a[2] * b[2]))) * 180 / Math.PI;
  seen.direction_error_deg = 0;
  for (const n of Object.keys(dirBuiltin)) {
    for (const [what, d] of [['VRM 0.x', dirV0], ['VRM 1.0', dirV1]]) {
      const e = angle(dirBuiltin[n], d[n]);
      seen.direction_error_deg = Math.max(seen.direction_error_deg, e);
      if (e > 12) fail(`${what}: ${n} points ${e.toFixed(1)} degrees off the built-in's`);
    }
  }

  // 4. "Perfect sync": a VRM with ARKit-named expressions gets the values as they are.
  await page.selectOption('#avatars', 'sync.vrm');
  await waitState((s) => s.name === 'sync.vrm', null, 'sync.vrm from the menu');
  st = await pageState();
  if (st.expressions_bound !== 2) fail(`sync.vrm binds ${st.expressions_bound} ARKit expressions, not 2`);
  await drive(['JawOpen', 'EyeBlinkLeft'], [0.7, 0.35], 30);
  await page.waitForFunction(() => {
    const e = window.undrivenPage.character.vrm.expressionManager;
    return Math.abs(e.getValue('JawOpen') - 0.7) < 0.02 && Math.abs(e.getValue('EyeBlinkLeft') - 0.35) < 0.02;
  }, null, { timeout: 10000 }).catch(async () => fail(`sync.vrm's JawOpen ${await exprValue('JawOpen')}`));
  // Its eyes turn through its lookAt: both looking to the subject's left
  // (+X) turn the eye bones that way.
  if ((await pageState()).missing.some((m) => /lookAt/.test(m))) fail('sync.vrm has a lookAt the page missed');
  await drive(['EyeLookOutLeft', 'EyeLookInLeft', 'EyeLookInRight', 'EyeLookOutRight', 'EyeLookUpLeft',
               'EyeLookDownLeft', 'EyeLookUpRight', 'EyeLookDownRight'], [1, 0, 1, 0, 0, 0, 0, 0], 30);
  await page.waitForFunction(() => {
    const v = window.undrivenPage.character.vrm;
    const eye = v.humanoid.getRawBoneNode('leftEye');
    const dir = new eye.position.constructor(0, 0, 1).applyQuaternion(eye.quaternion);
    return v.lookAt.yaw > 25 && dir.x > 0.08;  // 28.6 degrees asked, the eye turned 30/90 of it
  }, null, { timeout: 10000 }).catch(async () => fail(`the eyes did not turn: yaw ${await page.evaluate(() => window.undrivenPage.character.vrm.lookAt.yaw)}`));
  seen.look = await page.evaluate(() => {
    const v = window.undrivenPage.character.vrm, eye = v.humanoid.getRawBoneNode('leftEye');
    return [v.lookAt.yaw, new eye.position.constructor(0, 0, 1).applyQuaternion(eye.quaternion).x];
  });

  // 5. Broken avatars: said, and nothing else changes.
  for (const [file, words] of [['broken.vrm', /broken\.vrm: not a readable VRM/], ['headless.vrm', /required.*head/],
                               ['shapeless.vrm', /shapeless\.vrm: the VRM has no humanoid/]]) {
    const before = (await pageState()).frames_applied;
    const bytes = [...readFileSync(path.join(vrmDir, file))];
    if (file === 'headless.vrm') {  // dropped on the view, as a user drags a file
      await page.evaluate(([n, b]) => {
        const dt = new DataTransfer();
        dt.items.add(new File([new Uint8Array(b)], n, { type: 'model/gltf-binary' }));
        document.getElementById('stage').dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true, cancelable: true }));
      }, [file, bytes]);
    } else {
      await page.setInputFiles('#vrm', { name: file, mimeType: 'model/gltf-binary', buffer: Buffer.from(bytes) });
    }
    await waitState((s, w) => new RegExp(w).test(s.error), words.source, `${file}'s error`);
    st = await pageState();
    if (st.name !== 'sync.vrm') fail(`after ${file} the character is ${st.name}`);
    await waitState((s, b) => s.frames_applied > b + 20, before, `frames stopped after ${file}`);
    seen[file] = st.error;
  }

  // 6. Moving: two screenshots of the built-in, a second apart (web_test.py compares them).
  await page.click('#builtin');
  await waitState((s) => s.character === 'builtin', null, 'back to the built-in');
  // Frames on the new character before the first screenshot.
  const switched = (await pageState()).frames_applied;
  await waitState((s, b) => s.frames_applied > b + 20, switched, 'frames on the built-in');
  const box = await page.locator('#view').boundingBox();
  seen.view = box;
  await page.screenshot({ path: path.join(out, 'character_a.png') });
  await page.waitForTimeout(1000);  // the interval measured: "a second apart"
  await page.screenshot({ path: path.join(out, 'character_b.png') });

  // 7. The face alone, in a portrait: the mouth shut, then open (JawOpen 0.9).
  await page.goto(`${base}/?model=face&seed=4`);
  await waitState((s) => s.character === 'vrm' && s.frames_applied > 10, null, 'the face page');
  await page.click('#builtin');
  await waitState((s) => s.character === 'builtin', null, 'the face page\'s built-in');
  st = await pageState();
  if (st.bones_bound !== 1 || st.expressions_bound !== 52) fail(`the face alone binds ${JSON.stringify(st)}`);
  const mouthShot = async (jaw, name) => {
    await drive(['JawOpen', 'MouthClose', 'MouthFunnel', 'MouthPucker'], [jaw, 0, 0, 0], 30);
    await page.waitForFunction((j) => {
      const f = window.undriven; const k = f.header.names.indexOf('JawOpen');
      return f.latest && Math.abs(f.latest[k] - j) < 1e-3;
    }, jaw, { timeout: 10000 }).catch(() => fail(`JawOpen never reached ${jaw}`));
    // A few more frames drawn with it (the view shows what was applied).
    const at = (await pageState()).frames_applied;
    await waitState((s, b) => s.frames_applied > b + 3, at, `frames after JawOpen ${jaw}`);
    const p = await page.evaluate(() => window.undrivenScreen('mouth'));
    const clip = { x: box.x + p.x - 60, y: box.y + p.y - 50, width: 120, height: 100 };
    await page.screenshot({ path: path.join(out, name), clip });
    return p;
  };
  seen.mouth_shut = await mouthShot(0, 'mouth_shut.png');
  seen.mouth_open = await mouthShot(0.9, 'mouth_open.png');
  await page.screenshot({ path: path.join(out, 'character_face.png') });
  seen.final = await pageState();
  console.log(JSON.stringify(seen));
} finally {
  await browser.close();
}
