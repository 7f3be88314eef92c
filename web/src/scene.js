// The 3D view: one robot per controller drawn under the piecewise-constant-curvature (PCC)
// model — backbone arc, six disks, four cables — the base, the reference path and the traced
// tip paths. Robot coordinates (cm, z up) are used directly as three.js world coordinates.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

export const LENGTH = 30; // backbone length l, cm
const DISKS = 6; // joint disks, the first at the base
const ROUTING = 1.5; // cable routing radius r, cm
const DISK_RADIUS = 2; // cm
const ARC_POINTS = 41;

// Point and orientation at arc fraction s of a PCC robot bent by θ in the plane at angle α
// (eqs 5–6 with the length and the bend scaled by s).
function arcFrame(theta, alpha, s) {
  const t = theta * s;
  const l = LENGTH * s;
  // g = (1 − cos t)/t, h = sin t/t, by series near 0 (as the core does).
  const g = Math.abs(t) < 1e-4 ? t / 2 : (1 - Math.cos(t)) / t;
  const h = Math.abs(t) < 1e-4 ? 1 - (t * t) / 6 : Math.sin(t) / t;
  const position = new THREE.Vector3(l * Math.cos(alpha) * g, l * Math.sin(alpha) * g, l * h);
  // R = Rz(α)·Ry(t)·Rz(−α)
  const q = new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 0, 1), alpha)
    .multiply(new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 1, 0), t))
    .multiply(new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 0, 1), -alpha));
  return { position, quaternion: q };
}

// One robot: meshes updated in place by `pose(theta, alpha)`.
class Robot {
  constructor(scene, color, ghost) {
    const opacity = ghost ? 0.45 : 1;
    const material = (c) => new THREE.MeshStandardMaterial({ color: c, transparent: ghost, opacity, roughness: 0.6 });
    this.group = new THREE.Group();
    this.backbone = new THREE.Mesh(new THREE.BufferGeometry(), material(color));
    this.group.add(this.backbone);
    this.disks = [];
    const diskGeometry = new THREE.CylinderGeometry(DISK_RADIUS, DISK_RADIUS, 0.4, 32).rotateX(Math.PI / 2);
    for (let i = 0; i < DISKS; i++) {
      const disk = new THREE.Mesh(diskGeometry, material(i === DISKS - 1 ? 0xdddddd : 0xaaaaaa));
      this.disks.push(disk);
      this.group.add(disk);
    }
    this.cables = [];
    const cableColors = [0xd62728, 0x2ca02c, 0x1f77b4, 0xff7f0e];
    for (let i = 0; i < 4; i++) {
      const geometry = new THREE.BufferGeometry().setAttribute("position", new THREE.Float32BufferAttribute(new Float32Array(ARC_POINTS * 3), 3));
      const cable = new THREE.Line(geometry, new THREE.LineBasicMaterial({ color: cableColors[i], transparent: ghost, opacity }));
      this.cables.push(cable);
      this.group.add(cable);
    }
    scene.add(this.group);
    this.pose(0, 0);
  }

  pose(theta, alpha) {
    const points = [];
    const frames = [];
    for (let k = 0; k < ARC_POINTS; k++) {
      const f = arcFrame(theta, alpha, k / (ARC_POINTS - 1));
      points.push(f.position);
      frames.push(f);
    }
    this.backbone.geometry.dispose();
    this.backbone.geometry = new THREE.TubeGeometry(new THREE.CatmullRomCurve3(points), 40, 0.35, 8);
    for (let i = 0; i < DISKS; i++) {
      const f = arcFrame(theta, alpha, i / (DISKS - 1));
      this.disks[i].position.copy(f.position);
      this.disks[i].quaternion.copy(f.quaternion);
    }
    // Cable i runs through the hole at angle (i−1)·π/2 and radius r of every disk frame.
    for (let i = 0; i < 4; i++) {
      const hole = new THREE.Vector3(ROUTING * Math.cos((i * Math.PI) / 2), ROUTING * Math.sin((i * Math.PI) / 2), 0);
      const attribute = this.cables[i].geometry.getAttribute("position");
      frames.forEach((f, k) => {
        const p = hole.clone().applyQuaternion(f.quaternion).add(f.position);
        attribute.setXYZ(k, p.x, p.y, p.z);
      });
      attribute.needsUpdate = true;
      this.cables[i].geometry.computeBoundingSphere();
    }
  }

  dispose(scene) {
    scene.remove(this.group);
    this.backbone.geometry.dispose();
    for (const c of this.cables) c.geometry.dispose();
  }
}

// A polyline whose drawn length can grow (for the traced tip path).
function line(points, color, dashed) {
  const geometry = new THREE.BufferGeometry().setAttribute("position", new THREE.Float32BufferAttribute(points, 3));
  const material = dashed
    ? new THREE.LineDashedMaterial({ color, dashSize: 0.6, gapSize: 0.4 })
    : new THREE.LineBasicMaterial({ color });
  const l = new THREE.Line(geometry, material);
  if (dashed) l.computeLineDistances();
  return l;
}

// Whether WebGL is rendered in software (a throwaway context's renderer string).
function isSoftwareGl() {
  const gl = document.createElement("canvas").getContext("webgl2");
  if (!gl) return true;
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : "";
  gl.getExtension("WEBGL_lose_context")?.loseContext();
  return /swiftshader|llvmpipe|software/i.test(name);
}

export class RobotView {
  constructor(canvas) {
    this.canvas = canvas;
    // Software WebGL (SwiftShader, e.g. headless or without a GPU) cannot afford multisampling.
    this.software = isSoftwareGl();
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: !this.software });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xf4f6fa);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.1, 1000);
    this.camera.up.set(0, 0, 1);
    this.controls = new OrbitControls(this.camera, canvas);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.5);
    sun.position.set(30, -40, 60);
    this.scene.add(sun);
    // The base: a plate under the first disk, and a grid on the z = 0 plane.
    const base = new THREE.Mesh(new THREE.BoxGeometry(10, 10, 1), new THREE.MeshStandardMaterial({ color: 0x555b66 }));
    base.position.z = -0.7;
    this.scene.add(base);
    const grid = new THREE.GridHelper(60, 12, 0xb0b8c4, 0xd6dbe3).rotateX(Math.PI / 2);
    grid.position.z = -1.2;
    this.scene.add(grid);
    this.robots = [];
    this.traces = [];
    this.reference = null;
    this.resetView();
    this.resize();
    new ResizeObserver(() => this.resize()).observe(canvas);
    // Render on demand: only frames after a change (orbit, pose, path) are drawn.
    this.dirty = true;
    this.controls.addEventListener("change", () => { this.dirty = true; });
    this.renderer.setAnimationLoop(() => {
      if (!this.dirty) return;
      this.dirty = false;
      this.renderer.render(this.scene, this.camera);
    });
  }

  resize() {
    this.dirty = true;
    const { clientWidth: w, clientHeight: h } = this.canvas;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  resetView() {
    this.dirty = true;
    this.camera.position.set(45, -55, 40);
    this.controls.target.set(0, 0, 15);
    this.controls.update();
  }

  // Compiles the shaders of solid and ghost robots and paths up front (software GL can take a
  // few hundred ms), so that the first run does not stall the page.
  warmUp(colors) {
    this.setRobots(colors);
    this.setReference([0, 0, 30, 0, 0, 1, 1, 30, 0, 0]);
    this.setTraces([{ columns: { x: [0, 1], y: [0, 1], z: [30, 30] } }], colors);
    this.renderer.compile(this.scene, this.camera);
    this.renderer.render(this.scene, this.camera);
    this.setRobots(colors.slice(0, 1));
    this.setTraces([], colors);
  }

  // One robot per controller, the first solid and the others ghosts, in the given colours.
  setRobots(colors) {
    this.dirty = true;
    for (const r of this.robots) r.dispose(this.scene);
    for (const t of this.traces) { this.scene.remove(t); t.geometry.dispose(); }
    this.robots = colors.map((c, i) => new Robot(this.scene, c, i > 0));
    this.traces = [];
  }

  // The reference path (flat [x, y, z, θ, α] per sample) as a dashed line.
  setReference(flat) {
    this.dirty = true;
    if (this.reference) { this.scene.remove(this.reference); this.reference.geometry.dispose(); }
    const pts = [];
    for (let i = 0; i + 4 < flat.length; i += 5) pts.push(flat[i], flat[i + 1], flat[i + 2]);
    this.reference = line(pts, 0x333333, true);
    this.scene.add(this.reference);
  }

  // The tip traces, one per robot, from the logged x, y, z columns.
  setTraces(runs, colors) {
    this.dirty = true;
    for (const t of this.traces) { this.scene.remove(t); t.geometry.dispose(); }
    this.traces = runs.map(({ columns }, i) => {
      const pts = [];
      for (let k = 0; k < columns.x.length; k++) pts.push(columns.x[k], columns.y[k], columns.z[k]);
      const t = line(pts, colors[i], false);
      t.geometry.setDrawRange(0, 0);
      this.scene.add(t);
      return t;
    });
  }

  // Shows step `k` of the replay: poses from the log, traces drawn up to k.
  showStep(runs, k) {
    this.dirty = true;
    runs.forEach(({ columns }, i) => {
      const j = Math.min(k, columns.theta.length - 1);
      if (j >= 0) this.robots[i]?.pose(columns.theta[j], columns.alpha[j]);
      this.traces[i]?.geometry.setDrawRange(0, j + 1);
    });
  }

  // Live poses while the worker runs: states are [x, y, z, θ, α] per robot. At most 20 times
  // a second (10 in software GL) to leave the main thread free.
  showStates(states) {
    const now = performance.now();
    if (now - (this.lastLive ?? 0) < (this.software ? 100 : 50)) return;
    this.lastLive = now;
    this.dirty = true;
    states.forEach((s, i) => this.robots[i]?.pose(s[3], s[4]));
  }
}

// A robot for the Rig panel (rig.js), kept apart from setRobots' robots: hidden until posed.
export function addPanelRobot(view, color, ghost) {
  const robot = new Robot(view.scene, color, ghost);
  robot.group.visible = false;
  return {
    pose(theta, alpha) { robot.pose(theta, alpha); robot.group.visible = true; view.dirty = true; },
    hide() { if (robot.group.visible) { robot.group.visible = false; view.dirty = true; } },
  };
}
