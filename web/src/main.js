// The commissioning page: the service's state, the last Detects, and one Detect in 3D.
// Served by `grindvis serve` on its HTTP listener (data from /api/*, behind the service's
// bearer tokens), or opened offline from `grindvis detect --export-dir` (one Detect inlined).
import './style.css';
import { Viewer } from './viewer.js';
import { deviationColor } from './decode.js';

const $ = (id) => document.getElementById(id);
const esc = (s) => String(s ?? '').replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
const num = (v, d = 3) => (typeof v === 'number' && Number.isFinite(v) ? v.toFixed(d) : '–');
const pct = (v) => (typeof v === 'number' && Number.isFinite(v) ? `${(v * 100).toFixed(1)} %` : '–');

const TOKEN_KEY = 'grindvis-token';
const POLL_MS = 3000;

// What tests and people at the console can ask the page.
const page = { ready: false, selected: null, drawn: 0, detects: [], errors: [] };
window.grindvis = page;

class Unauthorized extends Error {}

async function api(path) {
  const token = sessionStorage.getItem(TOKEN_KEY);
  const headers = token ? { Authorization: `Bearer ${token}` } : {};
  const r = await fetch(path, { headers, cache: 'no-store' });
  if (r.status === 401) throw new Unauthorized((await r.json().catch(() => ({}))).error || 'token required');
  if (!r.ok) throw new Error(`${path}: ${r.status} ${(await r.json().catch(() => ({}))).error || r.statusText}`);
  return r.json();
}

function banner(text) {
  const b = $('banner');
  b.hidden = !text;
  b.textContent = text || '';
}

const viewer = new Viewer($('canvas'), $('layers'), showPick);
page.viewer = viewer;
page.pathPointOnScreen = (k) => viewer.screenOf(k);
page.pathPoints = () => viewer.pathPoints.length;
page.litPixels = () => viewer.litPixels();

function showPick(p) {
  const el = $('pick');
  if (!p) {
    el.hidden = true;
    return;
  }
  const v = (x) => (x ? `${num(x.x)}, ${num(x.y)}, ${num(x.z)}` : '–');
  el.hidden = false;
  el.innerHTML = `<h3>Target ${p.target + 1}, path point ${p.index + 1}</h3>
    <dl>
      <dt>position (mm)</dt><dd data-k="position">${v(p.point.position)}</dd>
      <dt>normal</dt><dd data-k="normal">${v(p.point.normal)}</dd>
      <dt>tangent</dt><dd data-k="tangent">${v(p.point.tangent)}</dd>
      <dt>excess (mm)</dt><dd data-k="excess">${num(p.point.excessMm)}</dd>
    </dl>`;
}

function legend(band) {
  const stops = [];
  for (let i = 0; i <= 40; i++) {
    const d = -5 * band + (10 * band * i) / 40;
    const c = deviationColor(d, band);
    stops.push(`rgb(${c.join(',')}) ${(i / 40) * 100}%`);
  }
  $('legend').innerHTML = `<div class="bar" style="background: linear-gradient(to right, ${stops.join(',')})"></div>
    <div class="ticks"><span>−${num(5 * band, 2)}</span><span>−${num(band, 2)}</span><span>0</span><span>+${num(band, 2)}</span><span>+${num(5 * band, 2)} mm</span></div>
    <div class="keys"><span class="k miss">missing</span><span class="k ok">within ±${num(band, 2)} mm</span><span class="k extra">extra</span><span class="k off">off the part</span></div>`;
}

function renderState(s) {
  $('service-line').textContent = `${s.service} ${s.version} · ${s.health} · gRPC ${s.grpcListen}${s.tls ? ' (TLS)' : ''}`;
  const cal = s.activeCalibration;
  const wps = (s.workpieces || []).map((w) => `<li>${esc(w.id)}${w.name ? ` — ${esc(w.name)}` : ''}</li>`).join('');
  $('state').innerHTML = `<h2>Service</h2><dl>
    <dt>health</dt><dd id="health">${esc(s.health)}</dd>
    <dt>version</dt><dd>${esc(s.version)}</dd>
    <dt>uptime</dt><dd>${num(s.uptimeS / 60, 1)} min</dd>
    <dt>robot</dt><dd>${esc(s.robot.name)} (${s.robot.joints} joints, scanner on joint ${s.robot.mountJoint})</dd>
    <dt>calibration</dt><dd>${cal ? esc(cal.id) : 'none active'} <small>(${s.calibrations} stored)</small></dd>
    <dt>queue</dt><dd id="queue">${s.queueDepth} job${s.queueDepth === 1 ? '' : 's'} <small>(${s.computeConcurrency} at once, ${s.queueLength} may wait)</small></dd>
    <dt>auth</dt><dd>${s.auth ? 'bearer tokens' : 'none'}</dd>
    </dl><h3>Workpieces (${(s.workpieces || []).length})</h3><ul class="wps">${wps || '<li>none</li>'}</ul>`;
}

function verdictBadge(d) {
  return `<span class="badge ${esc(d.verdict)}">${esc(d.verdict)}</span>`;
}

function renderList(list) {
  page.detects = list;
  const ol = $('detects');
  if (!list.length) {
    ol.innerHTML = '<li class="none">No Detect yet. Run one and it appears here.</li>';
    return;
  }
  ol.innerHTML = list
    .map(
      (d) => `<li data-id="${d.id}" class="${page.selected === d.id ? 'sel' : ''}">
        <div>#${d.id} ${verdictBadge(d)} <b>${esc(d.workpiece || 'ad hoc sample')}</b>${d.repeats > 1 ? ` <small>× ${d.repeats}</small>` : ''}</div>
        <div class="sub">${new Date(d.unixMs).toLocaleTimeString()} · ${d.targets} target${d.targets === 1 ? '' : 's'} · fitness ${num(d.registration?.fitness)} · ${num(d.ms, 0)} ms</div>
      </li>`,
    )
    .join('');
  for (const li of ol.querySelectorAll('li[data-id]')) li.addEventListener('click', () => select(Number(li.dataset.id), true));
}

function gateRow(name, value, limit, ok, fmt) {
  return `<tr class="${ok === false ? 'fail' : ''}"><td>${name}</td><td>${fmt(value)}</td><td>${limit}</td></tr>`;
}

function renderDetail(v) {
  const r = v.registration;
  const g = v.gate;
  const t = v.timings;
  let html = `<h2>Detect #${v.id} ${verdictBadge(v)} <small>${esc(v.code)}${v.repeats > 1 ? `, ${v.repeats} times in a row` : ''}</small></h2>`;
  html += `<p class="meta">${esc(v.workpiece || 'ad hoc sample')} · ${v.scanPoints.toLocaleString()} scan points · ${esc(v.caller)} · ${new Date(v.unixMs).toLocaleString()}</p>`;
  if (v.message) html += `<p class="reason" id="reason">${esc(v.message)}</p>`;
  if (r && g) {
    html += `<h3>Gate</h3><table class="gate"><tr><th></th><th>measured</th><th>limit</th></tr>
      ${gateRow('fitness', r.fitness, `≥ ${num(g.minFitness)}`, r.fitness >= g.minFitness, num)}
      ${gateRow('local fitness', r.localFitness, '', null, num)}
      ${gateRow('inlier RMSE (mm)', r.inlierRmseMm, `≤ ${num(g.maxRmseMm, 4)}`, r.inlierRmseMm <= g.maxRmseMm, (x) => num(x, 4))}
      ${gateRow('noise floor (mm)', r.noiseMm, '', null, (x) => num(x, 4))}
      ${gateRow('see-through', r.seeThrough, `≤ ${pct(g.maxSeeThrough)}`, (r.seeThrough || 0) <= g.maxSeeThrough, pct)}
      ${gateRow('seen-through region', r.seeThroughRegion, `≤ ${pct(g.maxSeeThroughRegion)}`, (r.seeThroughRegion || 0) <= g.maxSeeThroughRegion, pct)}
      ${gateRow('support', r.support, `≥ ${pct(g.minSupport)}`, (r.support ?? 1) >= g.minSupport, pct)}
      ${gateRow('clutter', r.clutter, '', null, pct)}
      ${g.runnerUpFitness != null ? gateRow('rival fitness', g.runnerUpFitness, `margin ${num(g.ambiguityMargin)}`, null, num) : ''}
      ${g.runnerUpOffsetMm != null ? gateRow('rival offset (mm)', g.runnerUpOffsetMm, '', null, (x) => num(x, 1)) : ''}
      ${g.runnerUpRmseMm != null ? gateRow('rival RMSE (mm)', g.runnerUpRmseMm, '', null, (x) => num(x, 4)) : ''}
      ${r.symmetric ? '<tr><td>symmetric</td><td colspan="2">the sample has an exact symmetry</td></tr>' : ''}
      </table>`;
  }
  if (t) {
    const stages = ['load', 'downsample', 'normals', 'features', 'coarse', 'icp', 'difference', 'targets'];
    const total = t.totalMs || 1;
    html += `<h3>Stages (${num(t.totalMs, 0)} ms)</h3><div class="stages">${stages
      .filter((s) => t[`${s}Ms`])
      .map((s) => `<div><span>${s}</span><i style="width:${(100 * t[`${s}Ms`]) / total}%"></i><b>${num(t[`${s}Ms`], 0)} ms</b></div>`)
      .join('')}</div>`;
  }
  if (v.paths && v.paths.length) {
    html += `<h3>Targets</h3><table class="targets" id="targets"><tr><th>#</th><th>points</th><th>max excess (mm)</th><th>width (mm)</th><th>length (mm)</th><th>path points</th></tr>${v.paths
      .map(
        (p, i) =>
          `<tr><td>${i + 1}</td><td>${Number(p.points).toLocaleString()}</td><td>${num(p.maxExcessMm)}</td><td>${num(p.widthMm, 2)}</td><td>${num(p.lengthMm, 1)}</td><td>${(p.path || []).length}</td></tr>`,
      )
      .join('')}</table>`;
  } else if (v.verdict === 'accepted') {
    html += '<p>No target: nothing to grind.</p>';
  }
  if (v.verdict === 'refused') {
    html += `<p class="hint">The scan is coloured by its distance to the refused best hypothesis (blue points, layer “Registered sample”): green within ±${num(v.toleranceMm, 2)} mm (the inlier distance) is what that pose explains, grey is farther than five times that.${v.rival ? ' Orange: the rival pose the ambiguity test weighed.' : ''}</p>`;
  }
  $('detail').innerHTML = html;
}

async function select(id, pinned) {
  if (pinned) page.pinned = true;
  page.selected = id;
  renderList(page.detects);
  try {
    const v = await api(`/api/detects/${id}`);
    // Another Detect was picked while this one loaded: show that one, not this.
    if (page.selected !== id) return;
    showView(v);
  } catch (e) {
    handle(e);
  }
}

function showView(v) {
  page.view = v;
  renderDetail(v);
  legend(v.toleranceMm || 0.1);
  // A refused Detect shows its best hypothesis: the sample layer on, so "why" is visible.
  if (v.verdict === 'refused') {
    viewer.visible.sample = true;
    const box = $('layer-sample');
    if (box) box.checked = true;
  }
  const { drawn } = viewer.show(v);
  page.drawn = drawn;
  $('empty').hidden = drawn > 0;
  if (!drawn) $('empty').textContent = v.verdict === 'error' ? 'No registration to show: the request was refused before one ran.' : 'Nothing to draw.';
  showPick(null);
  page.ready = true;
}

function handle(e) {
  if (e instanceof Unauthorized) {
    $('login').hidden = false;
    $('login-error').textContent = sessionStorage.getItem(TOKEN_KEY) ? e.message : '';
    $('service-line').textContent = 'token required';
    page.unauthorized = true;
    page.ready = true;
    return;
  }
  page.errors.push(String(e.message || e));
  banner(String(e.message || e));
}

async function refresh() {
  try {
    const [state, list] = await Promise.all([api('/api/state'), api('/api/detects')]);
    banner('');
    $('login').hidden = true;
    page.unauthorized = false;
    renderState(state);
    renderList(list);
    if (list.length && (!page.pinned || page.selected == null) && page.selected !== list[0].id) {
      await select(list[0].id, false);
    } else if (!list.length) {
      page.ready = true;
    }
  } catch (e) {
    handle(e);
  }
}

$('login').addEventListener('submit', (ev) => {
  ev.preventDefault();
  sessionStorage.setItem(TOKEN_KEY, $('token').value.trim());
  refresh();
});

const inlined = JSON.parse($('grindvis-view').textContent || 'null');
if (inlined) {
  // The offline copy: one Detect, no service.
  $('service-line').textContent = 'offline copy written by grindvis detect --export-dir';
  $('state').innerHTML = '<h2>Offline</h2><p>This file holds one Detect. Serve it live with <code>grindvis serve</code>.</p>';
  page.detects = [inlined];
  page.selected = inlined.id;
  renderList([inlined]);
  showView(inlined);
} else {
  refresh();
  setInterval(refresh, POLL_MS);
}
