// Drives the `undriven web` page in headless Chromium (Debian's, through
// playwright-core from client/web/node_modules) and checks what a person
// would: frames arrive, something is drawn, a pushed token plays, a mode
// switch starts a new session, bad commands are answered and change nothing.
//   node page_test.mjs URL SCREENSHOT.png
// Prints one JSON line of what it saw; exits non-zero on the first failure.
import { createRequire } from 'node:module';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, '../../client/web/package.json'));
const { chromium } = require('playwright-core');

const [url, shot] = process.argv.slice(2);
const fail = (what) => { console.error(`page_test: ${what}`); process.exit(1); };

const browser = await chromium.launch({
  executablePath: '/usr/bin/chromium', headless: true,
  args: ['--no-sandbox', '--disable-gpu', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
         '--disable-quic', '--no-first-run', '--disable-background-networking',
         '--disable-component-update', '--disable-sync'],
});
try {
  const page = await browser.newPage({ viewport: { width: 1200, height: 680 } });
  const logs = [];
  page.on('console', (m) => logs.push(m.text()));
  page.on('pageerror', (e) => logs.push(`pageerror: ${e.message}`));
  await page.goto(url);
  const probe = () => page.evaluate(() => window.undrivenProbe());
  try {
    await page.waitForFunction(() => window.undrivenProbe && window.undrivenProbe().frames >= 45, null,
                               { timeout: 20000 });
  } catch (e) {
    fail(`no frames within 20 s: ${JSON.stringify(await probe().catch(() => null))} ${logs.join(' | ')}`);
  }
  const first = await probe();
  if (first.lit < 2000) fail(`the character is not drawn: ${JSON.stringify(first)}`);
  const header = await page.evaluate(() => window.undriven.header);

  // A pushed token plays: the newest frames carry it.
  const token = Math.min(header.codebook - 1, 5);
  await page.fill('#token', String(token));
  await page.fill('#frames', '90');
  await page.click('#push');
  await page.waitForFunction((t) => window.undriven.history.slice(-10).every((x) => x === t), token,
                             { timeout: 5000 }).catch(() => fail(`pushed token ${token} never played`));

  // Bad commands: an error naming the problem; frames keep coming.
  const before = await page.evaluate(() => window.undriven.frames);
  await page.evaluate((k) => { window.undriven.send(`push ${k} 10`); window.undriven.send('dance now'); },
                      header.codebook + 100);
  await page.waitForFunction(() => window.undriven.errors.length >= 2, null, { timeout: 5000 })
    .catch(() => fail('bad commands got no error'));
  const errors = await page.evaluate(() => window.undriven.errors);
  if (!/token/i.test(errors[0])) fail(`out-of-range token error does not name the token: ${errors[0]}`);
  if (!/unknown command/.test(errors[1])) fail(`unknown command error: ${errors[1]}`);
  await page.waitForFunction((b) => window.undriven.frames > b + 15, before, { timeout: 5000 })
    .catch(() => fail('frames stopped after bad commands'));

  // A face follows a take: its chosen channels drive the character (the
  // page's file picker, a CSV the test writes); a glob matching none is said.
  let followed = null;
  if (header.kind === 'face') {
    const csv = 'JawOpen,MouthClose\n' + Array.from({ length: 150 }, () => '0.61,0.02').join('\n');
    await page.setInputFiles('#take', { name: 'line.csv', mimeType: 'text/csv', buffer: Buffer.from(csv) });
    await page.fill('#channels', 'JawOpen,MouthClose');
    await page.click('#follow');
    const jaw = header.names.indexOf('JawOpen');
    await page.waitForFunction((j) => window.undriven.latest && Math.abs(window.undriven.latest[j] - 0.61) < 1e-3,
                               jaw, { timeout: 10000 })
      .catch(async () => fail(`the followed take never drove JawOpen: ${JSON.stringify(await page.evaluate(() => [window.undriven.latest, window.undriven.errors, window.undriven.driving]))}`));
    followed = await page.evaluate(() => window.undriven.driving);
    const had = await page.evaluate(() => window.undriven.errors.length);
    await page.fill('#channels', 'Nope*');
    await page.click('#follow');
    await page.waitForFunction((n) => window.undriven.errors.length > n, had, { timeout: 5000 })
      .catch(() => fail('a channel glob matching nothing was not said'));
  }

  // Mode switch: a new session in that mode.
  await page.selectOption('#mode', 'autoregressive');
  await page.waitForFunction((s) => window.undriven.header.mode === 'autoregressive' &&
                             window.undriven.header.session !== s, header.session, { timeout: 10000 })
    .catch(() => fail('mode switch did not start an autoregressive session'));
  const switched = await page.evaluate(() => window.undriven.frames);
  await page.waitForFunction((b) => window.undriven.frames > b + 30, switched, { timeout: 10000 })
    .catch(() => fail('no frames after the mode switch'));

  const last = await probe();
  if (last.lit < 2000) fail(`the character went missing: ${JSON.stringify(last)}`);
  // The built-in character, bound to what this model drives: a body's 21
  // humanoid bones, or a face's head and its 52 ARKit shapes.
  const st = await page.evaluate(() => JSON.parse(document.body.dataset.state));
  const want = header.kind === 'body' ? [21, 0] : [1, 52];
  if (st.character !== 'builtin' || st.bones_bound !== want[0] || st.expressions_bound !== want[1] ||
      st.error || !(st.frames_applied > 30)) {
    fail(`the built-in character's state: ${JSON.stringify(st)}`);
  }
  await page.screenshot({ path: shot });
  const view = await page.locator('#view').boundingBox();
  console.log(JSON.stringify({ kind: last.kind, renderer: last.renderer, frames: last.frames,
                               distinct_tokens: last.tokens, lit_pixels: last.lit, first_session: header.session,
                               followed_pending: followed, errors, state: st, view }));
} finally {
  await browser.close();
}
