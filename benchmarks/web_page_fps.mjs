// What the `undriven web` page costs a browser, in headless Chromium on this
// machine's CPU (WebGL through SwiftShader: no GPU), for each page address
// given: animation frames a second (the page keeps up when it is near the
// display's 60), views drawn a second (the page draws when a stream frame
// arrives or the camera moves; a page without that counter draws every
// animation frame) and stream frames received a second.
//   node benchmarks/web_page_fps.mjs URL [URL ...]     (a running bridge's pages)
// Prints one JSON line per URL, over 8 s after a 3 s warm-up.
import { createRequire } from 'node:module';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(path.join(here, '../client/web/package.json'));
const { chromium } = require('playwright-core');
const browser = await chromium.launch({
  executablePath: '/usr/bin/chromium', headless: true,
  args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
});
try {
  for (const url of process.argv.slice(2)) {
    const page = await browser.newPage({ viewport: { width: 1200, height: 680 } });
    await page.goto(url);
    await page.waitForTimeout(3000);
    const r = await page.evaluate(() => new Promise((resolve) => {
      let n = 0;
      const p = window.undrivenPage;
      const f0 = window.undriven.frames, d0 = p ? p.drawn : 0, t0 = performance.now();
      const tick = () => {
        ++n;
        if (performance.now() - t0 < 8000) requestAnimationFrame(tick);
        else {
          const s = (performance.now() - t0) / 1000;
          resolve({ animation_frames_per_s: n / s, drawn_per_s: p ? (p.drawn - d0) / s : n / s,
                    stream_frames_per_s: (window.undriven.frames - f0) / s });
        }
      };
      requestAnimationFrame(tick);
    }));
    r.state = await page.evaluate(() => document.body.dataset.state || null);
    console.log(JSON.stringify({ url, ...r }));
    await page.close();
  }
} finally {
  await browser.close();
}
