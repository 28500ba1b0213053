// The Undriven page: live sessions over the `undriven web` WebSocket bridge
// (protocol in client/web_bridge.h) driving one character — the built-in
// one, or a VRM avatar the user drops on the page (or the bridge's
// --avatar). The body session moves its bones, the face session its
// expressions, head and eyes: two sessions, one character. The debugging
// view (blendshape bars, token timeline) is folded away underneath.
// Query: ?model=body,face (the sessions; default both) &mode=default|random|
// autoregressive|clips &seed=N (no seed: a new one each session)
// &action=A &style=S &camera=full|portrait.
//
// For tests, document.body.dataset.state holds, as JSON:
//   {"character": "builtin"|"vrm", "bones_bound", "expressions_bound",
//    "frames_applied", "error": "" or what went wrong, "missing": [...]}
import * as THREE from 'three';
import { OrbitControls } from './three/addons/controls/OrbitControls.js';
import { BuiltinCharacter, loadVrm } from './avatar.js';
import { DEFAULT_SKELETON, MOUTH_POINT, stand } from './builtin.js';

const params = new URLSearchParams(location.search);
const $ = (id) => document.getElementById(id);
const view = $('view');
const timeline = $('timeline');
const HISTORY = 320;  // frames the timeline shows
const BACKGROUND = 0x1b2029;

function say(text) { $('message').textContent = text; }

// ---- sessions: one WebSocket each ----
class Session {
  constructor(model) {
    this.model = model;
    this.header = null; this.frames = 0; this.tokens = new Set(); this.history = [];
    this.latest = null; this.chunk = null; this.errors = []; this.status = null; this.seq = 0;
    this.applied = -1;  // frames (of this.frames) the character has had
    const url = new URL('ws', location.href);
    url.protocol = location.protocol === 'https:' ? 'wss:' : 'ws:';
    // No seed in the page's address: the server picks one per session (two
    // tabs, two different characters); the status line shows it.
    const query = { model, mode: params.get('mode') || 'default' };
    if (params.get('seed')) query.seed = params.get('seed');
    for (const k of ['action', 'style']) if (params.get(k)) query[k] = params.get(k);
    url.search = new URLSearchParams(query).toString();
    this.ws = new WebSocket(url);
    this.ws.onmessage = (ev) => this.onMessage(JSON.parse(ev.data));
    this.ws.onclose = () => { if (!this.status) this.say('the bridge closed the connection'); };
    this.ws.onerror = () => this.say('cannot reach the bridge');
  }
  send(text) { this.ws.send(text); }
  say(text) { say(`${this.model}: ${text}`); }
  onMessage(m) {
    if (m.type === 'header') {
      const first = !this.header;
      this.header = m;
      onHeader(this, first);
    } else if (m.type === 'frames') {
      const n = m.tokens.length;
      this.seq = m.seq + n - 1;
      for (let i = 0; i < n; ++i) { this.tokens.add(m.tokens[i]); this.history.push(m.tokens[i]); }
      if (this.history.length > HISTORY) this.history.splice(0, this.history.length - HISTORY);
      if (n > 0) {
        this.latest = m.positions ? m.positions[n - 1] : m.values[n - 1];
        this.chunk = m;
      }
      this.frames += n;
    } else if (m.type === 'playing') {
      this.say(`playing for ${m.frames} frames, then back to the idle`);
    } else if (m.type === 'driving') {
      this.driving = m.pending;
    } else if (m.type === 'pushed') {
      this.say(`pushed; ${m.queued} frames queued`);
    } else if (m.type === 'error') {
      this.errors.push(m.message);
      this.say(m.message);
    } else if (m.type === 'status') {
      this.status = m;
      this.say(`session ended: ${m.code === 0 ? 'closed' : m.message}`);
    }
  }
}

const models = (params.get('model') || 'body,face').split(',').map((s) => s.trim()).filter(Boolean);
const sessions = models.map((m) => new Session(m));
const byKind = (kind) => sessions.find((s) => s.header && s.header.kind === kind) || null;

// What the page has seen; read by tests (tests/web/page_test.mjs) and handy
// in the console: the first session's state, and every session's.
const state = sessions[0];
state.sessions = sessions;
window.undriven = state;

// ---- the scene ----
const scene3 = { ok: false };
try {
  // A software renderer (SwiftShader: a browser without a GPU, a headless
  // box) gets no multisampling, which it cannot afford at the stream's rate.
  const probe = document.createElement('canvas').getContext('webgl2');
  const info = probe && probe.getExtension('WEBGL_debug_renderer_info');
  const name = info ? String(probe.getParameter(info.UNMASKED_RENDERER_WEBGL)) : '';
  const software = /swiftshader|llvmpipe|software/i.test(name);
  const renderer = new THREE.WebGLRenderer({ canvas: view, antialias: !software, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setClearColor(BACKGROUND);
  // Shadow maps too (a soft round shadow under the character stands in).
  renderer.shadowMap.enabled = !software;
  renderer.shadowMap.type = THREE.PCFShadowMap;
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  const scene = new THREE.Scene();
  scene.fog = new THREE.Fog(BACKGROUND, 8, 22);
  const camera = new THREE.PerspectiveCamera(30, view.width / view.height, 0.05, 100);
  scene.add(new THREE.HemisphereLight(0xdfe8ff, 0x3a3026, 1.6));
  const sun = new THREE.DirectionalLight(0xfff2e0, 2.2);
  sun.position.set(1.5, 4, 3);
  sun.castShadow = true;
  sun.shadow.mapSize.set(1024, 1024);
  Object.assign(sun.shadow.camera, { left: -2, right: 2, top: 2, bottom: -2, near: 0.5, far: 12 });
  scene.add(sun, sun.target);
  const fill = new THREE.DirectionalLight(0xc8d8ff, 0.6);
  fill.position.set(-2, 2, 1);
  scene.add(fill);
  const floor = new THREE.Mesh(new THREE.CircleGeometry(12, 64),
                               new THREE.MeshLambertMaterial({ color: 0x2a303a }));
  floor.rotation.x = -Math.PI / 2;
  floor.receiveShadow = true;
  const grid = new THREE.GridHelper(24, 48, 0x3d4654, 0x323a46);
  grid.position.y = 0.001;
  scene.add(floor, grid);
  const blob = new THREE.Mesh(new THREE.CircleGeometry(0.35, 32), new THREE.MeshBasicMaterial({
    color: 0x000000, transparent: true, opacity: 0.28, depthWrite: false }));
  blob.rotation.x = -Math.PI / 2;
  blob.position.y = 0.002;
  blob.visible = software;
  scene.add(blob);
  const controls = new OrbitControls(camera, view);
  controls.enableDamping = true;
  controls.target.set(0, 1, 0);
  camera.position.set(0.6, 1.3, 3.6);
  controls.addEventListener('change', () => { scene3.dirty = true; });
  Object.assign(scene3, { ok: true, renderer, scene, camera, sun, controls, floor, blob, software, gpu: name, dirty: true });
} catch (e) {
  say(`WebGL is unavailable (${e.message}): the character needs it; the debugging view below shows the streams`);
  $('debug').open = true;
}

// ---- the character ----
const page = {
  character: null, error: '', missing: [], framesApplied: 0, drawn: 0,
  camera: params.get('camera') || '', skeleton: null,
};
window.undrivenPage = page;
page.scene3 = scene3;  // the renderer, scene and camera (the console's, a benchmark's)

function setCharacter(c) {
  if (!scene3.ok) return;
  if (page.character && page.character !== c) {
    scene3.scene.remove(page.character.object);
    page.character.dispose();
  }
  page.character = c;
  scene3.dirty = true;
  c.object.traverse((o) => { if (o.isMesh) o.castShadow = true; });
  scene3.scene.add(c.object);
  // Until a body streams (or when none is served) it stands, arms down.
  if (!byKind('body')) stand((n) => c.bone(n), (q) => c.convert(q));
  for (const s of sessions) s.applied = -1;  // apply the newest frames again
  page.missing = c.describeMissing ? c.describeMissing(byKind('body') && byKind('body').header,
                                                       byKind('face') && byKind('face').header) : [];
  $('avatar-name').textContent = c.name;
  if (page.missing.length) say(`${c.name}: ${page.missing.join('; ')}; the rest is driven`);
}

function builtin() {
  const b = byKind('body');
  const h = b && b.header && b.header.humanoid ? b.header : null;
  return new BuiltinCharacter(h ? { names: h.humanoid, parents: h.humanoid_parents, rest: h.rest } : DEFAULT_SKELETON);
}
setCharacter(builtin());

async function useVrm(source, name) {
  try {
    setCharacter(await loadVrm(source, name));
    page.error = '';
  } catch (e) {
    // The stream and the character shown go on; the page says why.
    page.error = e.message;
    say(`${e.message}; keeping the ${page.character ? page.character.name : 'built-in'} character`);
  }
}
window.undrivenUseVrm = useVrm;

let avatarOffered = false;
function onHeader(s, first) {
  const h = s.header;
  if (first && h.kind === 'body' && page.character && page.character.kind === 'builtin' && h.humanoid) {
    setCharacter(builtin());  // on the performer's own proportions
  } else if (first && page.character && page.character.describeMissing) {
    setCharacter(page.character);  // what the avatar lacks of this stream
  }
  if (first) setupBars();
  if (!avatarOffered && h.avatars) {
    avatarOffered = true;
    const sel = $('avatars');
    for (const a of h.avatars) sel.add(new Option(a, a));
    sel.disabled = h.avatars.length === 0;
    if (h.avatar) { sel.value = h.avatar; useVrm(`avatars/${encodeURIComponent(h.avatar)}`, h.avatar); }
  }
  refreshTarget();
  const parts = sessions.filter((x) => x.header).map((x) => {
    const hh = x.header;
    const named = [hh.action, hh.style].filter(Boolean).join(', ');
    return `${hh.model} v${hh.version} · ${hh.kind} · ${hh.fps} fps · ${hh.codebook} tokens · ${hh.mode}${named ? ' · ' + named : ''} · seed ${hh.seed}`;
  });
  $('status').textContent = parts.join('  |  ');
  $('status').title = sessions.filter((x) => x.header).map((x) => `session ${x.header.session}; ?seed=${x.header.seed} repeats it`).join('\n');
}

// Drop a .vrm on the page, or pick one.
$('vrm').onchange = () => { const f = $('vrm').files[0]; if (f) f.arrayBuffer().then((b) => useVrm(b, f.name)); };
$('avatars').onchange = () => {
  const v = $('avatars').value;
  if (v === '-') setCharacter(builtin());
  else useVrm(`avatars/${encodeURIComponent(v)}`, v);
};
$('builtin').onclick = () => { setCharacter(builtin()); page.error = ''; $('avatars').value = '-'; };
$('stage').addEventListener('dragover', (e) => { e.preventDefault(); });
$('stage').addEventListener('drop', (e) => {
  e.preventDefault();
  const f = e.dataTransfer.files[0];
  if (f) f.arrayBuffer().then((b) => useVrm(b, f.name));
});

// ---- controls: which session a push or a label goes to ----
// The sessions that opened (a model the server does not serve has none).
function target() {
  return sessions.find((s) => s.header && s.model === $('target').value) ||
         sessions.find((s) => s.header) || sessions[0];
}
function refreshTarget() {
  const sel = $('target');
  const live = sessions.filter((s) => s.header);
  if (sel.options.length !== live.length) {
    const keep = sel.value;
    sel.innerHTML = '';
    for (const s of live) sel.add(new Option(s.model, s.model));
    if (live.some((s) => s.model === keep)) sel.value = keep;
  }
  const s = target();
  if (!s.header) return;
  const m = s.header;
  $('token').max = String(m.codebook - 1);
  for (const [id, names] of [['action', m.actions || []], ['style', m.styles || []]]) {
    const el = $(id);
    const keep = el.value;
    el.innerHTML = '';
    el.add(new Option('any', '-'));
    for (const n of names) el.add(new Option(n, n));
    // The session's own label (?action= / ?style=) is what the menu starts on.
    el.value = names.includes(keep) ? keep : (m[id] && names.includes(m[id]) ? m[id] : '-');
    el.disabled = names.length === 0;
  }
  $('play').disabled = !(m.actions && m.actions.length) && !(m.styles && m.styles.length);
}
$('target').onchange = refreshTarget;
$('push').onclick = () => target().send(`push ${$('token').value | 0} ${Math.max(1, $('frames').value | 0)}`);
$('mode').value = params.get('mode') || 'default';
$('mode').onchange = () => { for (const s of sessions) s.send(`mode ${$('mode').value}`); };
$('play').onclick = () => target().send(`play ${$('action').value} ${$('style').value} ${Math.max(0, +$('seconds').value || 0)}`);
$('camera').value = page.camera || 'auto';
$('camera').onchange = () => { page.camera = $('camera').value === 'auto' ? '' : $('camera').value; };

// ---- follow a take: its chosen channels drive the character ----
// A CSV with a header: Live Link Face's (Timecode, BlendshapeCount, then
// the channels) or the CLI's (the channels). Its rows are taken at the
// model's frame rate unless its Timecode counts frames at 60.
function parseTake(text, fps) {
  const rows = text.split(/\r?\n/).filter((l) => l.trim().length).map((l) => l.split(','));
  if (rows.length < 2) throw new Error('the file has no rows');
  let names = rows[0].map((x) => x.trim()), skip = 0;
  if (names[0] === 'Timecode') {
    skip = names[1] && /count/i.test(names[1]) ? 2 : 1;
    const frameOf = (r) => +(r[0].split(':')[3] || '0').split('.')[0];
    if (rows.slice(1).some((r) => frameOf(r) >= 30)) fps = 60;
  }
  names = names.slice(skip);
  const values = rows.slice(1).map((r) => r.slice(skip).map(Number));
  return { names, values, fps };
}

function globRe(g) {
  return new RegExp(`^${g.trim().replace(/[.+^${}()|[\]\\]/g, '\\$&').replace(/\*/g, '.*').replace(/\?/g, '.')}$`);
}

async function follow() {
  const file = $('take').files[0];
  const globs = $('channels').value.split(',').filter((g) => g.trim());
  // The session whose model has the chosen channels (a face take: the face).
  const s = sessions.find((x) => x.header && globs.some((g) => x.header.names.some((n) => globRe(g).test(n)))) ||
            target();
  if (!file || !s.header) { say('choose a take (a CSV) first'); return; }
  let take;
  try { take = parseTake(await file.text(), s.header.fps); } catch (e) { say(`${file.name}: ${e.message}`); return; }
  const chosen = [];
  for (const g of globs) {
    const re = globRe(g);
    const hit = s.header.names.filter((n) => re.test(n));
    if (!hit.length) { say(`channels: '${g}' matches none of the model's channels`); s.errors.push(`'${g}' matches none`); return; }
    for (const n of hit) if (!chosen.includes(n) && take.names.includes(n)) chosen.push(n);
  }
  if (!chosen.length) { say(`${file.name} has none of those channels`); return; }
  const cols = chosen.map((n) => take.names.indexOf(n));
  // From a little after the newest frame, at the take's own rate.
  const t0 = ((s.seq || 0) + 6) / s.header.fps, dt = 1 / take.fps;
  const per = Math.max(1, Math.floor(3000 / (chosen.length * 9)));  // samples a command (4 KiB)
  for (let i = 0; i < take.values.length; i += per) {
    const vals = take.values.slice(i, i + per).flatMap((r) => cols.map((c) => (+r[c]).toPrecision(6)));
    s.send(`channels 0 ${(t0 + i * dt).toFixed(6)} ${dt} ${chosen.join(',')} ${vals.join(' ')}`);
  }
  s.following = { names: chosen, t0, fps: take.fps, frames: take.values.length };
  say(`following ${file.name}: ${chosen.length} channels of ${s.model} for ${(take.values.length / take.fps).toFixed(1)} s`);
}
$('follow').onclick = () => { follow(); };

// ---- the debugging view: bars and the token timeline ----
let barEls = [];
function setupBars() {
  const f = byKind('face');
  if (!f || barEls.length) return;
  const bars = $('bars');
  bars.innerHTML = '';
  barEls = f.header.names.map((name) => {
    const row = document.createElement('div');
    row.className = 'bar';
    const label = document.createElement('span');
    label.textContent = name;
    const fill = document.createElement('div');
    row.append(label, fill);
    bars.append(row);
    return fill;
  });
}
function drawBars() {
  const f = byKind('face');
  if (!f || !f.latest) return;
  f.latest.forEach((x, i) => { if (barEls[i]) barEls[i].style.width = `${Math.max(0, Math.min(1, Math.abs(x))) * 140}px`; });
}

function tokenColor(t) { return `hsl(${(t * 137.508) % 360}, 65%, ${45 + (t % 3) * 8}%)`; }
function drawTimeline() {
  const c = timeline.getContext('2d'), W = timeline.width, H = timeline.height;
  c.fillStyle = '#0d0f12'; c.fillRect(0, 0, W, H);
  const rows = sessions.filter((s) => s.header);
  const rh = H / Math.max(1, rows.length), w = W / HISTORY;
  c.font = '11px sans-serif';
  rows.forEach((s, r) => {
    const hist = s.history, x0 = W - hist.length * w, y0 = r * rh;
    hist.forEach((t, i) => {
      c.fillStyle = tokenColor(t);
      c.fillRect(x0 + i * w, y0 + 14, Math.ceil(w), rh - 16);
      if (i === 0 || hist[i - 1] !== t) { c.fillStyle = '#ccd'; c.fillText(String(t), x0 + i * w + 1, y0 + 11); }
    });
    c.fillStyle = '#9ab'; c.fillText(s.model, 2, y0 + 11);
  });
}

// ---- each animation frame: the newest frames onto the character ----
const tmp = new THREE.Vector3(), focus = new THREE.Vector3(0, 1, 0), last = { t: 0 };
function apply() {
  const c = page.character;
  if (!c) return false;
  let changed = false;
  for (const s of sessions) {
    const m = s.chunk;
    if (!m || !s.header || s.frames === s.applied) continue;
    const n = m.tokens.length;
    if (s.header.kind === 'body') c.applyBody(s.header, m, n - 1);
    else c.applyFace(s.header, m, n - 1);
    // Frames that reached the character since the last animation frame
    // (the newest of them is what it shows).
    page.framesApplied += s.applied < 0 ? n : s.frames - s.applied;
    s.applied = s.frames;
    changed = true;
  }
  return changed;
}

function frameCamera(dt) {
  const c = page.character;
  if (!scene3.ok || !c) return;
  const hasBody = !!byKind('body'), hasFace = !!byKind('face');
  // Auto: a body alone whole, a face alone close, both from the hips up.
  const mode = page.camera || (hasBody ? (hasFace ? 'medium' : 'full') : 'portrait');
  let want, dist, height;
  if (mode === 'portrait') {
    want = c.headPosition(tmp).clone();
    dist = 0.95; height = 0.03;
  } else if (mode === 'medium') {
    const hips = c.bone('Hips'), head = c.headPosition(new THREE.Vector3());
    want = hips ? hips.getWorldPosition(tmp).clone().lerp(head, 0.62) : head;
    dist = 2.0; height = 0.12;
  } else {
    const hips = c.bone('Hips');
    want = hips ? hips.getWorldPosition(tmp).clone() : c.object.position.clone();
    want.y = Math.max(0.7, want.y * 0.95);
    dist = 4.2; height = 0.3;
  }
  // The camera follows the character: target and camera move together,
  // so an orbit the user dragged is kept.
  const k = 1 - Math.exp(-dt * 4);
  const before = focus.clone();
  if (page.cameraMode !== mode) {  // a new framing: jump to it
    page.cameraMode = mode;
    focus.copy(want);
    const face = new THREE.Vector3(0, 0, 1).applyQuaternion(c.object.quaternion);
    scene3.camera.position.copy(want).addScaledVector(face, dist).add(new THREE.Vector3(dist * 0.18, height, 0));
    scene3.controls.target.copy(focus);
    scene3.dirty = true;
    return;
  }
  focus.lerp(want, k);
  const moved = focus.clone().sub(before);
  if (moved.lengthSq() > 1e-10) scene3.dirty = true;
  scene3.controls.target.add(moved);
  scene3.camera.position.add(moved);
  const hips = c.bone('Hips');
  if (hips) { hips.getWorldPosition(scene3.blob.position); scene3.blob.position.y = 0.002; }
  scene3.sun.position.set(focus.x + 1.5, 4, focus.z + 3);
  scene3.sun.target.position.copy(focus);
}

function frame(ms) {
  const dt = Math.min(0.1, Math.max(0, (ms - last.t) / 1000));
  last.t = ms;
  if (apply()) scene3.dirty = true;
  if (page.character) page.character.update(dt);
  if (scene3.ok) {
    frameCamera(dt);
    scene3.controls.update();
    // Drawn when something changed: a frame arrived, the camera moved.
    if (scene3.dirty || (page.character && page.character.kind === 'vrm')) {
      scene3.renderer.render(scene3.scene, scene3.camera);
      scene3.dirty = false;
      ++page.drawn;
    }
  }
  if ($('debug').open) { drawBars(); drawTimeline(); }
  const c = page.character;
  const b = byKind('body'), f = byKind('face');
  const bound = c ? c.bound(b && b.header, f && f.header) : { bones: 0, expressions: 0 };
  document.body.dataset.state = JSON.stringify({
    character: c ? c.kind : 'none', name: c ? c.name : '', bones_bound: bound.bones,
    expressions_bound: bound.expressions, frames_applied: page.framesApplied, error: page.error,
    missing: page.missing, webgl: scene3.ok, software_renderer: !!scene3.software,
  });
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);

// The character's pixels in the view: the scene drawn with and without it,
// compared (a test's check that the character is drawn).
window.undrivenProbe = () => {
  let lit = 0;
  if (scene3.ok && page.character) {
    const { renderer, scene, camera } = scene3;
    const gl = renderer.getContext();
    const w = view.width, h = view.height;
    const read = () => { renderer.render(scene, camera); const d = new Uint8Array(w * h * 4); gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, d); return d; };
    const withIt = read();
    page.character.object.visible = false;
    const without = read();
    page.character.object.visible = true;
    renderer.render(scene, camera);
    for (let i = 0; i < withIt.length; i += 4) {
      if (Math.abs(withIt[i] - without[i]) + Math.abs(withIt[i + 1] - without[i + 1]) + Math.abs(withIt[i + 2] - without[i + 2]) > 30) ++lit;
    }
  }
  return { frames: state.frames, tokens: state.tokens.size, lit, renderer: scene3.ok ? 'webgl' : 'none',
           kind: state.header && state.header.kind, errors: state.errors };
};
// Where a bone (or the built-in's mouth) is in the view's pixels.
window.undrivenScreen = (what) => {
  const c = page.character;
  if (!c || !scene3.ok) return null;
  let p;
  if (what === 'mouth' && c.kind === 'builtin') {
    p = c.parts.head.localToWorld(new THREE.Vector3(...MOUTH_POINT));
  } else {
    const b = c.bone(what);
    if (!b) return null;
    p = b.getWorldPosition(new THREE.Vector3());
  }
  const q = p.project(scene3.camera);
  return { x: (q.x + 1) / 2 * view.width, y: (1 - q.y) / 2 * view.height };
};
