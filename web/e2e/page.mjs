// End-to-end check of the commissioning page in headless Chromium (playwright-core driving
// Debian's /usr/bin/chromium). Run by web/e2e/run.sh against a live `grindvis serve` that
// has answered an accepted, a refused and a failed Detect; prints PASS or throws.
//
//   node e2e/page.mjs --url http://127.0.0.1:PORT --token TOKEN --out DIR [--offline FILE]
import { chromium } from 'playwright-core';
import { mkdirSync } from 'node:fs';
import { join } from 'node:path';

const args = Object.fromEntries(
  process.argv.slice(2).reduce((acc, a, i, all) => (a.startsWith('--') ? [...acc, [a.slice(2), all[i + 1]]] : acc), []),
);
const url = args.url;
const token = args.token;
const out = args.out || 'target/page-e2e';
mkdirSync(out, { recursive: true });

function check(cond, what) {
  if (!cond) throw new Error(`FAIL: ${what}`);
  console.log(`ok: ${what}`);
}

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  args: [
    '--no-sandbox',
    '--disable-gpu',
    '--disable-background-networking',
    '--no-first-run',
    // WebGL without a GPU: ANGLE on SwiftShader, Chromium's software rasteriser.
    '--use-angle=swiftshader',
    '--enable-unsafe-swiftshader',
  ],
});

async function fresh(setup) {
  const ctx = await browser.newContext({ viewport: { width: 1400, height: 900 } });
  if (setup) await setup(ctx);
  const page = await ctx.newPage();
  const errors = [];
  page.on('console', (m) => m.type() === 'error' && errors.push(m.text()));
  page.on('pageerror', (e) => errors.push(String(e)));
  return { ctx, page, errors };
}

const ready = (page) => page.waitForFunction(() => window.grindvis && window.grindvis.ready, null, { timeout: 15000 });

try {
  // 1. Tokens configured, none given: the page holds no data and asks for one.
  {
    const { ctx, page } = await fresh();
    const r = await page.request.get(`${url}/api/detects`);
    check(r.status() === 401, `the API refuses without a token (${r.status()})`);
    await page.goto(url);
    await ready(page);
    check(await page.evaluate(() => window.grindvis.unauthorized === true), 'the page says a token is needed');
    check(await page.isVisible('#login'), 'the token form is shown');
    check((await page.locator('#detects li[data-id]').count()) === 0, 'no Detect is listed without a token');
    await page.screenshot({ path: join(out, 'no-token.png') });
    await page.fill('#token', 'not-a-token-of-this-service');
    await page.click('#login button');
    await page.waitForFunction(() => document.getElementById('login-error').textContent.length > 0);
    check((await page.textContent('#login-error')) === 'unknown token', 'a wrong token is refused');
    check((await page.locator('#detects li[data-id]').count()) === 0, 'and still lists nothing');
    await page.fill('#token', token);
    await page.click('#login button');
    await page.waitForFunction(() => document.querySelectorAll('#detects li[data-id]').length > 0);
    check(await page.isHidden('#login'), 'the right token opens the page');
    await ctx.close();
  }

  // 2. With the token: the Detects are listed, the newest drawn, a path point picked.
  // A tab that has the token already (given in the form before), so no request is refused.
  const { ctx, page, errors } = await fresh((c) => c.addInitScript((t) => sessionStorage.setItem('grindvis-token', t), token));
  const auth = { Authorization: `Bearer ${token}` };
  const list = await (await page.request.get(`${url}/api/detects`, { headers: auth })).json();
  const verdicts = list.map((d) => d.verdict);
  check(verdicts.includes('accepted') && verdicts.includes('refused') && verdicts.includes('error'), `the API lists ${verdicts.join(', ')}`);
  // The largest accepted Detect with targets: the payload and the time to draw it.
  const accepted = list
    .filter((d) => d.verdict === 'accepted' && d.targets > 0)
    .sort((a, b) => b.scanPoints - a.scanPoints)[0];
  check(!!accepted, 'an accepted Detect with targets is kept');
  const full = await page.request.get(`${url}/api/detects/${accepted.id}`, { headers: auth });
  const payload = (await full.body()).length;
  const view = JSON.parse((await full.body()).toString());
  check(payload < 5e6, `the page's payload of a ${view.scanPoints.toLocaleString('en')}-point Detect is under 5 MB (${(payload / 1e6).toFixed(2)} MB, ${view.scan.count.toLocaleString('en')} points drawn)`);

  const t0 = Date.now();
  await page.goto(url);
  await page.waitForFunction((n) => window.grindvis.detects.length === n && window.grindvis.view, list.length, { timeout: 15000 });
  check((await page.locator('#detects li[data-id]').count()) === list.length, `all ${list.length} Detects are listed`);
  check(await page.evaluate((id) => window.grindvis.view.id === id, list[0].id), 'the newest is shown first');
  check((await page.textContent('#health')) === 'SERVING', 'the service state is shown');

  await page.click(`#detects li[data-id="${accepted.id}"]`);
  await page.waitForFunction((id) => window.grindvis.view && window.grindvis.view.id === id && window.grindvis.pathPoints() > 0, accepted.id);
  const openMs = Date.now() - t0;
  console.log(`figure: page open to the ${view.scanPoints.toLocaleString('en')}-point Detect #${accepted.id} drawn: ${openMs} ms`);
  await page.waitForTimeout(200);
  const lit = await page.evaluate(() => window.grindvis.litPixels());
  check(lit > 2000, `the 3D canvas renders the points (${lit} lit pixels)`);
  check((await page.locator('#targets tr').count()) === view.paths.length + 1, `the ${view.paths.length} targets are tabled`);
  await page.screenshot({ path: join(out, 'accepted.png') });

  // Pick the middle path point of the first target and read its figures.
  const first = view.paths[0].path;
  const k = Math.floor(first.length / 2);
  const at = await page.evaluate((i) => window.grindvis.pathPointOnScreen(i), k);
  await page.mouse.click(at.x, at.y);
  await page.waitForSelector('#pick:not([hidden])');
  const excess = await page.textContent('#pick [data-k="excess"]');
  const want = first[k].excessMm.toFixed(3);
  check(excess === want, `picking path point ${k + 1} shows its excess (${excess} mm, API ${want} mm)`);
  const pos = await page.textContent('#pick [data-k="position"]');
  const p = first[k].position;
  check(pos === `${p.x.toFixed(3)}, ${p.y.toFixed(3)}, ${p.z.toFixed(3)}`, `and its position (${pos})`);
  await page.screenshot({ path: join(out, 'picked.png') });

  // Toggle the scan off: fewer lit pixels.
  await page.uncheck('#layer-scan');
  const litOff = await page.evaluate(() => window.grindvis.litPixels());
  check(litOff < lit, `hiding the scan layer clears its points (${lit} → ${litOff} lit pixels)`);
  await page.check('#layer-scan');

  // A refused Detect: the reason and the refused hypothesis.
  const refused = list.find((d) => d.verdict === 'refused');
  await page.click(`#detects li[data-id="${refused.id}"]`);
  await page.waitForFunction((id) => window.grindvis.view && window.grindvis.view.id === id, refused.id);
  const reason = await page.textContent('#reason');
  check(reason.includes('registration'), `a refused Detect shows why: “${reason.slice(0, 90)}…”`);
  const gateRows = await page.$$eval('table.gate tr', (trs) =>
    trs.map((tr) => ({ cells: [...tr.children].map((td) => td.textContent), fail: tr.classList.contains('fail') })),
  );
  const row = (name) => gateRows.find((r) => r.cells[0] === name);
  check(row('fitness')?.fail === true, 'its gate table marks the fitness it failed (limit 0.999)');
  const region = row('seen-through region');
  check(region?.cells[2] === '≤ 1.0 %' && region.fail === false, `and lists the seen-through region within its limit (${region?.cells})`);
  check(
    await page.evaluate(() => window.grindvis.view.sample.count > 0 && window.grindvis.viewer.visible.sample && window.grindvis.drawn > window.grindvis.view.scan.count),
    'and draws its best hypothesis (the sample layer, on) over the scan',
  );
  await page.screenshot({ path: join(out, 'refused.png') });

  const failed = list.find((d) => d.verdict === 'error');
  await page.click(`#detects li[data-id="${failed.id}"]`);
  await page.waitForFunction((id) => window.grindvis.view && window.grindvis.view.id === id, failed.id);
  check((await page.textContent('#reason')).length > 0, `a failed Detect shows its error (${failed.code})`);

  check(errors.length === 0, `no console errors${errors.length ? `: ${errors.join(' | ')}` : ''}`);
  await ctx.close();

  // 3. The offline copy from `grindvis detect --export-dir`.
  if (args.offline) {
    const { ctx: c2, page: p2, errors: e2 } = await fresh();
    await p2.goto(`file://${args.offline}`);
    await p2.waitForFunction(() => window.grindvis && window.grindvis.ready && window.grindvis.drawn > 0, null, { timeout: 15000 });
    await p2.waitForTimeout(200);
    const litOffline = await p2.evaluate(() => window.grindvis.litPixels());
    check(litOffline > 2000, `the offline HTML draws its Detect with no service (${litOffline} lit pixels)`);
    check((await p2.evaluate(() => window.grindvis.pathPoints())) > 0, 'with its paths');
    check(e2.length === 0, `no console errors offline${e2.length ? `: ${e2.join(' | ')}` : ''}`);
    await p2.screenshot({ path: join(out, 'offline.png') });
    await c2.close();
  }
  console.log('PASS: commissioning page');
} finally {
  await browser.close();
}
