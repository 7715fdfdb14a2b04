// End-to-end test of the playground in Debian's Chromium (playwright-core, no browser
// download): every task opens and runs, the shipped NeedlePick policy succeeds, K match rows
// show, a bad file is refused in the page, and the canvas is not blank.
//
//   node tests/e2e/playground.mjs           the test (exit 1 on a failure)
//   node tests/e2e/playground.mjs --bench   frame rate at 1280x720 and wasm env steps/s
//
// It serves the repository root itself; web/pkg must be built (scripts/build-web.sh).
import { createServer } from 'node:http';
import { readFile, mkdir, writeFile } from 'node:fs/promises';
import { extname, join, normalize } from 'node:path';
import { inflateSync } from 'node:zlib';
import { chromium } from 'playwright-core';

const root = new URL('../..', import.meta.url).pathname;
const bench = process.argv.includes('--bench');
const types = { '.html': 'text/html', '.js': 'text/javascript', '.wasm': 'application/wasm', '.safetensors': 'application/octet-stream' };

const server = createServer(async (req, res) => {
  let path = normalize(decodeURIComponent(new URL(req.url, 'http://x').pathname)).replace(/^(\.\.[/\\])+/, '');
  if (path.endsWith('/')) path += 'index.html';
  try {
    const body = await readFile(join(root, path));
    res.writeHead(200, { 'content-type': types[extname(path)] || 'application/octet-stream' });
    res.end(body);
  } catch {
    res.writeHead(404);
    res.end();
  }
});
await new Promise((ok) => server.listen(0, '127.0.0.1', ok));
const url = `http://127.0.0.1:${server.address().port}/`;

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  headless: true,
  args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist',
    '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run', '--disable-quic',
    // WEBGPU=1: SwiftShader's Vulkan behind WebGPU instead of WebGL2 (toolchain.md's flags).
    ...(process.env.WEBGPU ? ['--enable-unsafe-webgpu', '--enable-features=Vulkan', '--use-vulkan=swiftshader', '--use-webgpu-adapter=swiftshader'] : [])],
});
const page = await browser.newPage({ viewport: { width: 1700, height: 1000 } });
const problems = [];
page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
page.on('console', (m) => {
  if (m.type() === 'error' || /panicked/.test(m.text())) problems.push(`console ${m.type()}: ${m.text()}`);
});

let passed = 0, failed = 0;
async function check(name, f) {
  try {
    await f();
    passed += 1;
    console.log(`ok   ${name}`);
  } catch (e) {
    failed += 1;
    console.log(`FAIL ${name}: ${e.message}`);
  }
}
function assert(cond, msg) { if (!cond) throw new Error(msg); }
const text = (id) => page.getByTestId(id).textContent();

async function runEpisode() {
  await page.selectOption('#speed', '10');
  await page.getByTestId('play').click();
  await page.waitForFunction(() => /step 50 /.test(document.querySelector('[data-testid=status]').textContent), null, { timeout: 30000 });
}

/// Decodes an 8-bit RGBA/RGB, non-interlaced PNG (what Chromium writes) to pixel rows.
function decodePng(buf) {
  let pos = 8, width = 0, height = 0, channels = 4;
  const idat = [];
  while (pos < buf.length) {
    const len = buf.readUInt32BE(pos), type = buf.toString('ascii', pos + 4, pos + 8);
    const data = buf.subarray(pos + 8, pos + 8 + len);
    if (type === 'IHDR') { width = data.readUInt32BE(0); height = data.readUInt32BE(4); channels = data[9] === 6 ? 4 : 3; }
    if (type === 'IDAT') idat.push(data);
    pos += 12 + len;
  }
  const raw = inflateSync(Buffer.concat(idat)), stride = width * channels;
  const out = Buffer.alloc(height * stride);
  for (let y = 0; y < height; y++) {
    const f = raw[y * (stride + 1)], line = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let x = 0; x < stride; x++) {
      const a = x >= channels ? out[y * stride + x - channels] : 0, b = y ? out[(y - 1) * stride + x] : 0;
      const c = x >= channels && y ? out[(y - 1) * stride + x - channels] : 0;
      const p = a + b - c, pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c);
      const pred = [0, a, b, (a + b) >> 1, pa <= pb && pa <= pc ? a : pb <= pc ? b : c][f];
      out[y * stride + x] = (line[x] + pred) & 255;
    }
  }
  return { width, height, channels, pixels: out };
}

await page.goto(url);
await page.waitForFunction(() => window.__acssil?.ready, null, { timeout: 60000 });
const backend = await page.evaluate(() => window.__acssil.backend);
console.log(`renderer: ${backend}`);

if (bench) {
  // Frames per second over five one-second windows after a warm-up (shader compilation),
  // with the policy playing and the K = 5 ghosts drawn; and the wasm side of a frame
  // (triangles, upload, encode: `drawMs`), which bounds what the renderer itself allows.
  await page.getByTestId('play').click();
  await page.waitForTimeout(6000);
  const windows = [];
  for (let i = 0; i < 5; i++) {
    await page.waitForTimeout(1000);
    windows.push(await page.evaluate(() => window.__acssil.fps));
  }
  const fps = windows.sort((a, b) => a - b)[2];
  const drawMs = await page.evaluate(() => Number(window.__acssil.drawMs.toFixed(2)));
  const steps = await page.evaluate(async () => {
    const m = await import('./web/pkg/acssil_web.js');
    return Object.fromEntries(['needle-pick', 'gauze-retrieve', 'peg-transfer', 'needle-regrasp']
      .map((t) => [t, Math.round(m.bench_env(t, 100, 0n, () => performance.now()))]));
  });
  console.log(JSON.stringify({ renderer: backend, canvas: '1280x720', fps_median: fps, fps_windows: windows, wasm_draw_ms: drawMs, wasm_steps_per_s_with_reset: steps }));
} else {
  await check('the page starts without errors', async () => {
    assert(['WebGL2', 'WebGPU'].includes(backend), `renderer ${backend}`);
    assert(/step 0/.test(await text('status')), await text('status'));
  });

  for (const task of ['needle-pick', 'gauze-retrieve', 'peg-transfer', 'needle-regrasp']) {
    await check(`${task}: opens, runs 50 steps, shows K match rows`, async () => {
      await page.getByTestId('task-select').selectOption(task);
      await page.waitForFunction((t) => document.querySelector('[data-testid=status]').textContent.includes('step 0'), task);
      const policies = await page.getByTestId('policy-select').locator('option').allTextContents();
      assert(policies.includes('scripted expert') && policies.includes('random'), `policies ${policies}`);
      await runEpisode();
      const rows = await page.getByTestId('knn-row').count();
      assert(rows === 5, `${rows} match rows for K = 5`);
    });
  }

  await check('needle-pick: the shipped policy reaches success', async () => {
    await page.getByTestId('task-select').selectOption('needle-pick');
    await page.waitForFunction(() => document.querySelector('[data-testid=policy-select] option[value=shipped]'));
    await page.getByTestId('policy-select').selectOption('shipped');
    await page.getByTestId('seed-input').fill(process.env.E2E_SEED || '1');
    await page.getByTestId('seed-input').dispatchEvent('change');
    await runEpisode();
    assert((await text('success')) === 'yes', `success ${await text('success')}, ${await text('status')}`);
  });

  await check('demo playback replays the file exactly', async () => {
    await page.selectOption('#demo', '7');
    await page.click('#play-demo');
    await page.waitForFunction(() => /step 50 /.test(document.querySelector('[data-testid=status]').textContent), null, { timeout: 30000 });
    const status = await text('status');
    assert(/demo 7/.test(status) && /replay = file/.test(status), status);
    assert((await text('success')) === 'yes', 'the demo succeeds');
    assert((await page.getByTestId('policy-select').inputValue()) === 'demo', 'the policy select shows the playback');
  });

  await check('K changes the number of match rows', async () => {
    await page.fill('#k', '3');
    await page.dispatchEvent('#k', 'change');
    assert((await page.getByTestId('knn-row').count()) === 3, 'K = 3');
    await page.fill('#k', '5');
    await page.dispatchEvent('#k', 'change');
  });

  await check('a bad file shows a clear error and the playground keeps running', async () => {
    await page.getByTestId('file-input').setInputFiles({ name: 'bad.safetensors', mimeType: 'application/octet-stream', buffer: Buffer.from('not a tensor file') });
    await page.waitForFunction(() => document.querySelector('[data-testid=error]').textContent.length > 0);
    const err = await text('error');
    assert(/bad\.safetensors was not loaded/.test(err), err);
    const other = await readFile(join(root, 'assets/demos/peg-transfer.safetensors'));
    await page.getByTestId('file-input').setInputFiles({ name: 'peg.safetensors', mimeType: 'application/octet-stream', buffer: other });
    await page.waitForFunction(() => /peg\.safetensors/.test(document.querySelector('[data-testid=error]').textContent));
    const pegErr = await text('error');
    assert(/peg-transfer/.test(pegErr), pegErr);
    // Sentences for people: what the file is, never Rust's debug formatting.
    assert(/as a policy, .*it is a demo file/.test(pegErr), pegErr);
    for (const shown of [err, pegErr]) assert(!/Some\(|None|\{ /.test(shown), shown);
    await page.getByTestId('reset').click();
    await page.getByTestId('step').click();
    assert(/step 1 /.test(await text('status')), await text('status'));
  });

  await check('the canvas shows a rendered scene', async () => {
    // A clip of the page, not an element screenshot: the canvas redraws every frame, and
    // an element screenshot waits for it to be "stable".
    const box = await page.getByTestId('canvas').boundingBox();
    const png = await page.screenshot({ clip: box });
    await mkdir(join(root, 'test-results'), { recursive: true });
    await writeFile(join(root, 'test-results/playground.png'), await page.screenshot());
    const { pixels, channels, width, height } = decodePng(png);
    const colours = new Set();
    let off = 0;
    for (let i = 0; i < width * height; i++) {
      const [r, g, b] = pixels.subarray(i * channels, i * channels + 3);
      colours.add((r << 16) | (g << 8) | b);
      if (Math.abs(r - 23) + Math.abs(g - 26) + Math.abs(b - 33) > 30) off += 1;
    }
    assert(colours.size > 200, `${colours.size} distinct colours`);
    assert(off / (width * height) > 0.05, `${(100 * off / (width * height)).toFixed(1)}% of pixels differ from the background`);
  });

  await check('no error or panic reached the console', async () => {
    assert(problems.length === 0, problems.join(' | '));
  });
  console.log(`test result: ${failed ? 'FAILED' : 'ok'}. ${passed} passed; ${failed} failed`);
}

await browser.close();
server.close();
process.exit(failed ? 1 : 0);
