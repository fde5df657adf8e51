// The layers of a Detect view as the service sends them (crates/service/src/page/view.rs):
// base64 of little-endian int16 triples about `origin`, `stepMm` per unit, and optionally
// int16 deviations in µm with -32768 for "not on the part".

export const OFF_PART = -32768;

function bytes(b64) {
  const s = atob(b64);
  const out = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out;
}

function int16s(b64) {
  const b = bytes(b64);
  const view = new DataView(b.buffer);
  const out = new Int16Array(b.length >> 1);
  for (let i = 0; i < out.length; i++) out[i] = view.getInt16(2 * i, true);
  return out;
}

/** Positions (mm, relative to `centre`) and deviations (mm, NaN off the part) of a layer. */
export function decodeLayer(layer, centre) {
  const q = int16s(layer.positions);
  const n = layer.count;
  const pos = new Float32Array(3 * n);
  for (let i = 0; i < n; i++) {
    for (let k = 0; k < 3; k++) {
      pos[3 * i + k] = layer.origin[k] + layer.stepMm * q[3 * i + k] - centre[k];
    }
  }
  let dev = null;
  if (layer.deviationUm) {
    const d = int16s(layer.deviationUm);
    dev = new Float32Array(n);
    for (let i = 0; i < n; i++) dev[i] = d[i] === OFF_PART ? NaN : d[i] * 1e-3;
  }
  return { pos, dev, count: n };
}

const lerp = (a, b, t) => a.map((v, k) => v + (b[k] - v) * t);
const clamp01 = (t) => Math.min(1, Math.max(0, t));

/** The tolerance-band colour (0–255 RGB) of a deviation `d` (mm) in a band of ±`band` mm:
 * green inside, red for extra material, blue for missing, darker up to four bands out, grey
 * off the part. The same colours as the PLY exports and the PNG report. */
export function deviationColor(d, band) {
  const b = Math.max(band, 1e-6);
  if (Number.isNaN(d)) return [150, 150, 150];
  if (Math.abs(d) <= b) return [40, 170, 60];
  if (d > 0) return lerp([255, 160, 140], [190, 0, 0], clamp01((d - b) / (4 * b)));
  return lerp([140, 175, 255], [0, 30, 190], clamp01((-d - b) / (4 * b)));
}
