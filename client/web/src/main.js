// The Undriven page: one live session over the `undriven web` WebSocket
// bridge (protocol in client/web_bridge.h). The body is drawn as a skeleton
// with three.js, the face as blendshape bars and a 2-D face; a token
// timeline runs underneath. Query: ?model=face|body&mode=default|random|
// autoregressive&seed=N (no seed: a new one each session).
import * as THREE from 'three';

const params = new URLSearchParams(location.search);
const $ = (id) => document.getElementById(id);
const view = $('view');
const timeline = $('timeline');
const HISTORY = 320;  // frames the timeline shows

// What the page has seen; read by tests (tests/web/page_test.mjs) and handy
// in the console.
const state = {
  header: null, frames: 0, tokens: new Set(), history: [], latest: null,
  errors: [], renderer: 'none', status: null,
};
window.undriven = state;
state.send = (text) => ws.send(text);  // a raw bridge command (tests)

function say(text) { $('message').textContent = text; }

// ---- body: a skeleton in three.js (2-D canvas if WebGL is unavailable) ----
let three = null;  // {renderer, scene, camera, bones, joints, fitted}
let ctx2d = null;

function setupBody(h) {
  const parents = h.parents;
  const bones = [];
  parents.forEach((p, j) => { if (p >= 0) bones.push([p, j]); });
  const drawn = [...new Set(bones.flat())];  // joints on a bone
  try {
    const renderer = new THREE.WebGLRenderer({ canvas: view, antialias: true, preserveDrawingBuffer: true });
    renderer.setClearColor(0x0d0f12);
    const scene = new THREE.Scene();
    const camera = new THREE.PerspectiveCamera(40, view.width / view.height, 1, 10000);
    const lineGeom = new THREE.BufferGeometry();
    lineGeom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(bones.length * 6), 3));
    const lines = new THREE.LineSegments(lineGeom, new THREE.LineBasicMaterial({ color: 0x5cb8ff }));
    const pointGeom = new THREE.BufferGeometry();
    pointGeom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(drawn.length * 3), 3));
    const points = new THREE.Points(pointGeom, new THREE.PointsMaterial({ color: 0xffd27a, size: 4, sizeAttenuation: false }));
    scene.add(lines, points);
    three = { renderer, scene, camera, bones, drawn, lines, points, grid: null, height: 0 };
    state.renderer = 'webgl';
  } catch (e) {
    ctx2d = view.getContext('2d');
    three = { bones, fallback: true };
    state.renderer = '2d';
    say(`WebGL is unavailable (${e.message}); drawing the skeleton in 2-D`);
  }
}

function drawBody(pos, t) {
  const bones = three.bones;
  if (three.fallback) {
    const c = ctx2d;
    c.fillStyle = '#0d0f12'; c.fillRect(0, 0, view.width, view.height);
    let top = 1; for (let i = 1; i < pos.length; i += 3) top = Math.max(top, pos[i]);
    const s = view.height * 0.8 / top, a = t * 0.3;
    const px = (j) => view.width / 2 + s * (pos[3 * j] * Math.cos(a) + pos[3 * j + 2] * Math.sin(a));
    const py = (j) => view.height * 0.9 - s * pos[3 * j + 1];
    c.strokeStyle = '#5cb8ff'; c.lineWidth = 2; c.beginPath();
    for (const [p, j] of bones) { c.moveTo(px(p), py(p)); c.lineTo(px(j), py(j)); }
    c.stroke();
    return;
  }
  const lp = three.lines.geometry.attributes.position;
  bones.forEach(([p, j], b) => {
    for (let k = 0; k < 3; ++k) { lp.array[6 * b + k] = pos[3 * p + k]; lp.array[6 * b + 3 + k] = pos[3 * j + k]; }
  });
  lp.needsUpdate = true;
  const pp = three.points.geometry.attributes.position;
  three.drawn.forEach((j, i) => { for (let k = 0; k < 3; ++k) pp.array[3 * i + k] = pos[3 * j + k]; });
  pp.needsUpdate = true;
  if (!three.grid) {  // fit the camera and floor to the character once
    let top = 1; for (let i = 1; i < pos.length; i += 3) top = Math.max(top, pos[i]);
    three.height = top;
    three.grid = new THREE.GridHelper(top * 3, 12, 0x334455, 0x222a33);
    three.scene.add(three.grid);
  }
  const h = three.height, a = t * 0.25;
  three.camera.position.set(Math.sin(a) * h * 1.7, h * 0.8, Math.cos(a) * h * 1.7);
  three.camera.lookAt(0, h * 0.5, 0);
  three.renderer.render(three.scene, three.camera);
}

// ---- face: blendshape bars and a 2-D face ----
let barEls = [];

function setupFace(h) {
  ctx2d = view.getContext('2d');
  state.renderer = '2d';
  const bars = $('bars');
  bars.innerHTML = '';
  barEls = h.names.map((name) => {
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

function drawFace(values, names) {
  const v = (n) => { const i = names.indexOf(n); return i < 0 ? 0 : Math.max(0, Math.min(1, values[i])); };
  const raw = (n) => { const i = names.indexOf(n); return i < 0 ? 0 : values[i]; };
  values.forEach((x, i) => { if (barEls[i]) barEls[i].style.width = `${Math.max(0, Math.min(1, x)) * 140}px`; });
  const c = ctx2d, W = view.width, H = view.height;
  c.fillStyle = '#0d0f12'; c.fillRect(0, 0, W, H);
  c.save();
  // Head rotation (radians in Live Link Face): yaw and pitch shift, roll turns.
  c.translate(W / 2 + raw('HeadYaw') * 300, H / 2 - raw('HeadPitch') * 300);
  c.rotate(-raw('HeadRoll'));
  c.fillStyle = '#e8c4a0'; c.beginPath(); c.ellipse(0, 0, 150, 195, 0, 0, 2 * Math.PI); c.fill();
  const eye = (side, sign) => {
    const open = Math.max(0.04, 1 - v(`EyeBlink${side}`) + 0.5 * v(`EyeWide${side}`) - 0.3 * v(`EyeSquint${side}`));
    const x = sign * 58, y = -40;
    c.fillStyle = '#fff'; c.beginPath(); c.ellipse(x, y, 30, 18 * Math.min(open, 1.3), 0, 0, 2 * Math.PI); c.fill();
    const lookX = (v(`EyeLookOut${side}`) - v(`EyeLookIn${side}`)) * sign * 14;
    const lookY = (v(`EyeLookDown${side}`) - v(`EyeLookUp${side}`)) * 8;
    if (open > 0.2) { c.fillStyle = '#2a3b55'; c.beginPath(); c.arc(x + lookX, y + lookY, 9, 0, 2 * Math.PI); c.fill(); }
    const brow = y - 30 - 22 * (v('BrowInnerUp') + v(`BrowOuterUp${side}`)) / 2 + 14 * v(`BrowDown${side}`);
    c.strokeStyle = '#5a3a22'; c.lineWidth = 6; c.beginPath();
    c.moveTo(x - 30 * sign, brow + 6 * v(`BrowDown${side}`)); c.lineTo(x + 30 * sign, brow - 4 * v(`BrowOuterUp${side}`)); c.stroke();
  };
  eye('Left', -1); eye('Right', 1);
  const jaw = v('JawOpen'), smileL = v('MouthSmileLeft'), smileR = v('MouthSmileRight');
  const width = 60 * (1 - 0.5 * (v('MouthPucker') + v('MouthFunnel')) + 0.3 * (v('MouthStretchLeft') + v('MouthStretchRight')));
  const y = 95 + 20 * jaw;
  c.fillStyle = '#7a2e2e'; c.beginPath();
  c.moveTo(-width, y - 18 * smileL);
  c.quadraticCurveTo(0, y - 6 + 50 * jaw + 10 * (smileL + smileR), width, y - 18 * smileR);
  c.quadraticCurveTo(0, y - 6 - 4 * (v('MouthRollUpper')), -width, y - 18 * smileL);
  c.fill();
  c.restore();
}

// ---- token timeline ----
function tokenColor(t) { return `hsl(${(t * 137.508) % 360}, 65%, ${45 + (t % 3) * 8}%)`; }

function drawTimeline() {
  const c = timeline.getContext('2d'), W = timeline.width, H = timeline.height;
  c.fillStyle = '#0d0f12'; c.fillRect(0, 0, W, H);
  const w = W / HISTORY, hist = state.history;
  const x0 = W - hist.length * w;
  c.font = '11px sans-serif';
  hist.forEach((t, i) => {
    c.fillStyle = tokenColor(t);
    c.fillRect(x0 + i * w, 18, Math.ceil(w), H - 18);
    if (i === 0 || hist[i - 1] !== t) { c.fillStyle = '#ccd'; c.fillText(String(t), x0 + i * w + 1, 13); }
  });
}

// ---- the connection ----
const wsUrl = new URL('ws', location.href);
wsUrl.protocol = location.protocol === 'https:' ? 'wss:' : 'ws:';
// No seed in the page's address: the server picks one per session (two tabs,
// two different characters); the status line shows it, and ?seed=N repeats it.
const query = { model: params.get('model') || 'face', mode: params.get('mode') || 'default' };
if (params.get('seed')) query.seed = params.get('seed');
// ?action=bow&style=tired: the character's own labels (what it idles in).
for (const k of ['action', 'style']) if (params.get(k)) query[k] = params.get(k);
wsUrl.search = new URLSearchParams(query).toString();
$('mode').value = params.get('mode') || 'default';
const ws = new WebSocket(wsUrl);

ws.onmessage = (ev) => {
  const m = JSON.parse(ev.data);
  if (m.type === 'header') {
    const first = !state.header;
    state.header = m;
    if (first) (m.kind === 'body' ? setupBody : setupFace)(m);
    $('token').max = String(m.codebook - 1);
    // The model's labels in the menus (a face's style is its emotion).
    for (const [id, names] of [['action', m.actions || []], ['style', m.styles || []]]) {
      const sel = $(id);
      if (sel.options.length === 1) {
        for (const n of names) sel.add(new Option(n, n));
        // The session's own label (?action= / ?style=) is what the menu starts on.
        if (m[id] && names.includes(m[id])) sel.value = m[id];
      }
      sel.disabled = names.length === 0;
    }
    $('play').disabled = !(m.actions && m.actions.length) && !(m.styles && m.styles.length);
    const named = [m.action, m.style].filter(Boolean).join(', ');
    $('status').textContent = `${m.model} v${m.version} · ${m.kind} · ${m.fps} fps · ${m.codebook} tokens · ${m.mode}${named ? ' · ' + named : ''} · seed ${m.seed}`;
    $('status').title = `session ${m.session}; ?seed=${m.seed} repeats this motion`;
  } else if (m.type === 'frames') {
    const n = m.tokens.length;
    state.seq = m.seq + n - 1;
    for (let i = 0; i < n; ++i) {
      state.tokens.add(m.tokens[i]);
      state.history.push(m.tokens[i]);
    }
    if (state.history.length > HISTORY) state.history.splice(0, state.history.length - HISTORY);
    if (n > 0) state.latest = m.positions ? m.positions[n - 1] : m.values[n - 1];
    state.frames += n;
  } else if (m.type === 'playing') {
    say(`playing for ${m.frames} frames, then back to the idle`);
  } else if (m.type === 'driving') {
    state.driving = m.pending;
  } else if (m.type === 'pushed') {
    say(`pushed; ${m.queued} frames queued`);
  } else if (m.type === 'error') {
    state.errors.push(m.message);
    say(m.message);
  } else if (m.type === 'status') {
    state.status = m;
    say(`session ended: ${m.code === 0 ? 'closed' : m.message}`);
  }
};
ws.onclose = () => { if (!state.status) say('bridge closed the connection'); };
ws.onerror = () => say('cannot reach the bridge');

$('push').onclick = () => ws.send(`push ${$('token').value | 0} ${Math.max(1, $('frames').value | 0)}`);
$('mode').onchange = () => ws.send(`mode ${$('mode').value}`);
$('play').onclick = () => ws.send(`play ${$('action').value} ${$('style').value} ${Math.max(0, +$('seconds').value || 0)}`);

// ---- follow a take: its chosen channels drive the character ----
// A CSV with a header: Live Link Face's (Timecode, BlendshapeCount, then
// the channels) or the CLI's (the channels). Its rows are taken at the
// model's frame rate unless its Timecode counts frames at 60.
function parseTake(text) {
  const rows = text.split(/\r?\n/).filter((l) => l.trim().length).map((l) => l.split(','));
  if (rows.length < 2) throw new Error('the file has no rows');
  let names = rows[0].map((x) => x.trim()), skip = 0, fps = state.header.fps;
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
  if (!file || !state.header) { say('choose a take (a CSV) first'); return; }
  let take;
  try { take = parseTake(await file.text()); } catch (e) { say(`${file.name}: ${e.message}`); return; }
  const globs = $('channels').value.split(',').filter((g) => g.trim());
  const chosen = [];
  for (const g of globs) {
    const re = globRe(g);
    const hit = state.header.names.filter((n) => re.test(n));
    if (!hit.length) { say(`channels: '${g}' matches none of the model's channels`); state.errors.push(`'${g}' matches none`); return; }
    for (const n of hit) if (!chosen.includes(n) && take.names.includes(n)) chosen.push(n);
  }
  if (!chosen.length) { say(`${file.name} has none of those channels`); return; }
  const cols = chosen.map((n) => take.names.indexOf(n));
  // From a little after the newest frame, at the take's own rate.
  const t0 = ((state.seq || 0) + 6) / state.header.fps, dt = 1 / take.fps;
  const per = Math.max(1, Math.floor(3000 / (chosen.length * 9)));  // samples a command (4 KiB)
  for (let i = 0; i < take.values.length; i += per) {
    const vals = take.values.slice(i, i + per).flatMap((r) => cols.map((c) => (+r[c]).toPrecision(6)));
    ws.send(`channels 0 ${(t0 + i * dt).toFixed(6)} ${dt} ${chosen.join(',')} ${vals.join(' ')}`);
  }
  state.following = { names: chosen, t0, fps: take.fps, frames: take.values.length };
  say(`following ${file.name}: ${chosen.length} channels for ${(take.values.length / take.fps).toFixed(1)} s`);
}
$('follow').onclick = () => { follow(); };

function frame(ms) {
  if (state.latest && state.header) {
    if (state.header.kind === 'body') drawBody(state.latest, ms / 1000);
    else drawFace(state.latest, state.header.names);
  }
  drawTimeline();
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);

// Pixels of the view that differ from its background: a test's check that
// something was drawn.
window.undrivenProbe = () => {
  const c = document.createElement('canvas');
  c.width = view.width; c.height = view.height;
  const g = c.getContext('2d');
  g.drawImage(view, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data;
  let lit = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (Math.abs(d[i] - 0x0d) + Math.abs(d[i + 1] - 0x0f) + Math.abs(d[i + 2] - 0x12) > 30) ++lit;
  }
  return { frames: state.frames, tokens: state.tokens.size, lit, renderer: state.renderer,
           kind: state.header && state.header.kind, errors: state.errors };
};
