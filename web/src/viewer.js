// The 3D view of one Detect: the scan coloured by deviation, the registered sample, the
// rival pose, the paths with their normals and tangents; orbit, zoom, layers, picking.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { decodeLayer, deviationColor } from './decode.js';

const LAYERS = [
  ['scan', 'Scan (deviation)'],
  ['sample', 'Registered sample'],
  ['rival', 'Rival pose'],
  ['paths', 'Paths'],
  ['normals', 'Normals'],
  ['tangents', 'Tangents'],
];

export class Viewer {
  constructor(canvas, layersEl, onPick) {
    this.canvas = canvas;
    this.onPick = onPick;
    // preserveDrawingBuffer: the canvas can be read back (screenshots, tests).
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(0x1d2127);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.1, 1e5);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener('change', () => this.render());
    this.objects = {};
    this.visible = { scan: true, sample: false, rival: true, paths: true, normals: true, tangents: false };
    this.pathPoints = [];
    this.buildToggles(layersEl);
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
    canvas.addEventListener('pointerdown', (e) => (this.down = [e.clientX, e.clientY]));
    canvas.addEventListener('pointerup', (e) => {
      if (this.down && Math.hypot(e.clientX - this.down[0], e.clientY - this.down[1]) < 4) this.pick(e);
    });
    this.resize();
  }

  buildToggles(el) {
    el.innerHTML = '';
    for (const [key, label] of LAYERS) {
      const id = `layer-${key}`;
      const row = document.createElement('label');
      row.innerHTML = `<input type="checkbox" id="${id}"> ${label}`;
      const box = row.querySelector('input');
      box.checked = this.visible[key];
      box.addEventListener('change', () => {
        this.visible[key] = box.checked;
        if (this.objects[key]) this.objects[key].visible = box.checked;
        this.render();
      });
      el.appendChild(row);
    }
  }

  resize() {
    const p = this.canvas.parentElement;
    const w = Math.max(p.clientWidth, 1);
    const h = Math.max(p.clientHeight, 1);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  clear() {
    for (const o of Object.values(this.objects)) {
      this.scene.remove(o);
      o.traverse?.((c) => {
        c.geometry?.dispose();
        c.material?.dispose();
      });
    }
    this.objects = {};
    this.pathPoints = [];
  }

  /** Shows `view` (a DetectView from the service); returns what was drawn. */
  show(view) {
    this.clear();
    const ref = view.scan || view.sample;
    if (!ref) {
      this.render();
      return { drawn: 0 };
    }
    const centre = ref.origin;
    this.centre = centre;
    const band = view.toleranceMm || 0.1;
    let drawn = 0;
    if (view.scan) {
      const { pos, dev, count } = decodeLayer(view.scan, centre);
      const col = new Float32Array(3 * count);
      for (let i = 0; i < count; i++) {
        const c = dev ? deviationColor(dev[i], band) : [200, 200, 200];
        col.set([c[0] / 255, c[1] / 255, c[2] / 255], 3 * i);
      }
      this.objects.scan = this.points(pos, col, null, 1.6);
      drawn += count;
    }
    if (view.sample) {
      const { pos } = decodeLayer(view.sample, centre);
      this.objects.sample = this.points(pos, null, 0x7fa6e8, 1.4);
      drawn += pos.length / 3;
    }
    if (view.rival) {
      const { pos } = decodeLayer(view.rival, centre);
      this.objects.rival = this.points(pos, null, 0xf0a030, 1.4);
      drawn += pos.length / 3;
    }
    this.buildPaths(view.paths || [], centre, ref);
    for (const [k, o] of Object.entries(this.objects)) {
      o.visible = this.visible[k];
      this.scene.add(o);
    }
    this.frame(ref, centre);
    this.render();
    return { drawn };
  }

  points(pos, colors, color, size) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    if (colors) g.setAttribute('color', new THREE.BufferAttribute(colors, 3));
    const m = new THREE.PointsMaterial({
      size,
      sizeAttenuation: false,
      vertexColors: !!colors,
      color: colors ? 0xffffff : color,
    });
    return new THREE.Points(g, m);
  }

  buildPaths(targets, centre, ref) {
    const rel = (v) => new THREE.Vector3(v.x - centre[0], v.y - centre[1], v.z - centre[2]);
    const paths = new THREE.Group();
    const normals = [];
    const tangents = [];
    const arrow = Math.max(ref.stepMm * 32767 * 0.04, 0.5);
    targets.forEach((t, ti) => {
      const pts = (t.path || []).filter((p) => p.position);
      if (!pts.length) return;
      const line = pts.map((p) => rel(p.position));
      paths.add(new THREE.Line(new THREE.BufferGeometry().setFromPoints(line), new THREE.LineBasicMaterial({ color: 0xffe14d })));
      const dots = new THREE.Points(
        new THREE.BufferGeometry().setFromPoints(line),
        new THREE.PointsMaterial({ size: 6, sizeAttenuation: false, color: 0xffe14d }),
      );
      paths.add(dots);
      pts.forEach((p, i) => {
        this.pathPoints.push({ target: ti, index: i, point: p, at: line[i] });
        if (p.normal) normals.push(line[i], line[i].clone().add(new THREE.Vector3(p.normal.x, p.normal.y, p.normal.z).multiplyScalar(arrow)));
        if (p.tangent) tangents.push(line[i], line[i].clone().add(new THREE.Vector3(p.tangent.x, p.tangent.y, p.tangent.z).multiplyScalar(arrow)));
      });
    });
    this.objects.paths = paths;
    this.objects.normals = new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(normals), new THREE.LineBasicMaterial({ color: 0x4de3ff }));
    this.objects.tangents = new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(tangents), new THREE.LineBasicMaterial({ color: 0xff6ad5 }));
  }

  /** Looks at the scan from the scanner (the frame's origin), as the sensor saw it. */
  frame(ref, centre) {
    const radius = Math.max(ref.stepMm * 32767 * 0.8, 1);
    const c = new THREE.Vector3(0, 0, 0);
    const toScanner = new THREE.Vector3(-centre[0], -centre[1], -centre[2]);
    if (toScanner.length() < 1e-6) toScanner.set(0, 0, 1);
    toScanner.normalize();
    const dist = radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2));
    this.camera.position.copy(c.clone().add(toScanner.multiplyScalar(dist)));
    this.camera.up.set(0, -1, 0);
    this.camera.near = dist / 100;
    this.camera.far = dist * 100;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(c);
    this.controls.update();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  /** Client coordinates of a path point (for tests and the pick marker). */
  screenOf(k) {
    const p = this.pathPoints[k];
    if (!p) return null;
    const v = p.at.clone().project(this.camera);
    const r = this.canvas.getBoundingClientRect();
    return { x: r.left + ((v.x + 1) / 2) * r.width, y: r.top + ((1 - v.y) / 2) * r.height };
  }

  /** The path point nearest the click on screen, within 10 px. */
  pick(e) {
    if (!this.visible.paths) return;
    let best = null;
    let bestD = 10;
    for (let k = 0; k < this.pathPoints.length; k++) {
      const s = this.screenOf(k);
      const d = Math.hypot(s.x - e.clientX, s.y - e.clientY);
      if (d < bestD) {
        bestD = d;
        best = this.pathPoints[k];
      }
    }
    this.onPick(best);
  }

  /** Count of canvas pixels that differ from the background (a render check). */
  litPixels() {
    const gl = this.renderer.getContext();
    const w = gl.drawingBufferWidth;
    const h = gl.drawingBufferHeight;
    const px = new Uint8Array(4 * w * h);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
    let n = 0;
    for (let i = 0; i < px.length; i += 4) {
      if (Math.abs(px[i] - 0x1d) + Math.abs(px[i + 1] - 0x21) + Math.abs(px[i + 2] - 0x27) > 30) n++;
    }
    return n;
  }
}
