// The 3D view: one robot per controller drawn under the piecewise-constant-curvature (PCC)
// model — backbone arc, six disks, four cables — the base, the reference path and the traced
// tip paths. Robot coordinates (cm, z up) are used directly as three.js world coordinates.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { CanvasPainter } from "./painter.js";

export const LENGTH = 30; // backbone length l, cm
const DISKS = 6; // joint disks, the first at the base
const ROUTING = 1.5; // cable routing radius r, cm
const DISK_RADIUS = 2; // cm
const ARC_POINTS = 41; // frames along the arc; disk j sits on frame j·(ARC_POINTS − 1)/(DISKS − 1)
const TUBE_RADIUS = 0.35; // cm
const TUBE_SIDES = 8;
const CABLE_COLORS = [0xd62728, 0x2ca02c, 0x1f77b4, 0xff7f0e];
// Every pose of the robot lies in this sphere around the base (the tip is at most l away).
const REACH = new THREE.Sphere(new THREE.Vector3(0, 0, 0), LENGTH + DISK_RADIUS + 1);

// The frame at arc fraction s of a PCC robot bent by θ in the plane at angle α (eqs 5–6 with
// the length and the bend scaled by s), written into `position` and `quaternion`. The rotation
// R = Rz(α)·Ry(θs)·Rz(−α) is a turn by θs about (−sin α, cos α, 0); its z axis is the tangent.
const AXIS = new THREE.Vector3();
function arcFrame(theta, alpha, s, position, quaternion) {
  const t = theta * s;
  const l = LENGTH * s;
  // g = (1 − cos t)/t, h = sin t/t, by series near 0 (as the core does).
  const g = Math.abs(t) < 1e-4 ? t / 2 : (1 - Math.cos(t)) / t;
  const h = Math.abs(t) < 1e-4 ? 1 - (t * t) / 6 : Math.sin(t) / t;
  position.set(l * Math.cos(alpha) * g, l * Math.sin(alpha) * g, l * h);
  quaternion.setFromAxisAngle(AXIS.set(-Math.sin(alpha), Math.cos(alpha), 0), t);
}

// Unit offsets in a disk's plane: the tube's sides, and the cable holes at angle (i−1)·π/2.
const SIDES = Array.from({ length: TUBE_SIDES }, (_, j) => new THREE.Vector3(Math.cos((2 * Math.PI * j) / TUBE_SIDES), Math.sin((2 * Math.PI * j) / TUBE_SIDES), 0));
const HOLES = [0, 1, 2, 3].map((i) => new THREE.Vector3(ROUTING * Math.cos((i * Math.PI) / 2), ROUTING * Math.sin((i * Math.PI) / 2), 0));

// Scratch objects for `Robot.pose` (no allocation per frame).
const frame = { position: new THREE.Vector3(), quaternion: new THREE.Quaternion() };
const offset = new THREE.Vector3();
const diskMatrix = new THREE.Matrix4();
const ONE = new THREE.Vector3(1, 1, 1);

// The materials of a robot in `color`, solid or ghost: made once and kept, so that their shaders,
// compiled by `RobotView.warmUp`, are never released and compiled again mid-run.
const MATERIALS = new Map();
function robotMaterials(color, ghost) {
  const key = `${color}/${ghost}`;
  if (!MATERIALS.has(key)) {
    const see = ghost ? { transparent: true, opacity: 0.45 } : {};
    MATERIALS.set(key, {
      tube: new THREE.MeshStandardMaterial({ color, roughness: 0.6, ...see }),
      disks: new THREE.MeshStandardMaterial({ color: 0xffffff, roughness: 0.6, ...see }),
      cables: new THREE.LineBasicMaterial({ vertexColors: true, ...see }),
    });
  }
  return MATERIALS.get(key);
}

// One robot in three draw calls — the backbone tube, the six disks (instanced), the four
// cables (one set of line segments) — whose vertices `pose(theta, alpha)` rewrites in place.
class Robot {
  constructor(scene, color, ghost) {
    const materials = robotMaterials(color, ghost);
    this.color = new THREE.Color(color).getHex(); // sRGB 0xrrggbb
    this.ghost = ghost;
    // What CanvasPainter needs to draw this robot from its buffers.
    this.shape = { arcPoints: ARC_POINTS, sides: TUBE_SIDES, cableColors: CABLE_COLORS, diskRadius: DISK_RADIUS };
    this.group = new THREE.Group();
    this.group.userData.robot = this;
    // The backbone: a tube of TUBE_SIDES vertices around each arc frame.
    const tube = new THREE.BufferGeometry();
    tube.setAttribute("position", new THREE.BufferAttribute(new Float32Array(ARC_POINTS * TUBE_SIDES * 3), 3).setUsage(THREE.DynamicDrawUsage));
    tube.setAttribute("normal", new THREE.BufferAttribute(new Float32Array(ARC_POINTS * TUBE_SIDES * 3), 3).setUsage(THREE.DynamicDrawUsage));
    const index = [];
    for (let k = 0; k + 1 < ARC_POINTS; k++) {
      for (let j = 0; j < TUBE_SIDES; j++) {
        const a = k * TUBE_SIDES + j, b = k * TUBE_SIDES + ((j + 1) % TUBE_SIDES);
        index.push(a, b, a + TUBE_SIDES, b, b + TUBE_SIDES, a + TUBE_SIDES);
      }
    }
    tube.setIndex(index);
    tube.boundingSphere = REACH.clone();
    this.backbone = new THREE.Mesh(tube, materials.tube);
    // The disks, the top one lighter.
    const disk = new THREE.CylinderGeometry(DISK_RADIUS, DISK_RADIUS, 0.4, 32).rotateX(Math.PI / 2);
    this.disks = new THREE.InstancedMesh(disk, materials.disks, DISKS);
    this.disks.instanceMatrix.setUsage(THREE.DynamicDrawUsage);
    const grey = new THREE.Color();
    for (let i = 0; i < DISKS; i++) this.disks.setColorAt(i, grey.setHex(i === DISKS - 1 ? 0xdddddd : 0xaaaaaa));
    this.disks.boundingSphere = REACH.clone();
    // The cables: segments between consecutive frames, coloured per cable.
    const segments = 4 * (ARC_POINTS - 1) * 2;
    const cables = new THREE.BufferGeometry();
    cables.setAttribute("position", new THREE.BufferAttribute(new Float32Array(segments * 3), 3).setUsage(THREE.DynamicDrawUsage));
    const colors = new Float32Array(segments * 3);
    const c = new THREE.Color();
    for (let v = 0; v < segments; v++) c.setHex(CABLE_COLORS[Math.floor(v / (2 * (ARC_POINTS - 1)))]).toArray(colors, v * 3);
    cables.setAttribute("color", new THREE.BufferAttribute(colors, 3));
    cables.boundingSphere = REACH.clone();
    this.cables = new THREE.LineSegments(cables, materials.cables);
    this.group.add(this.backbone, this.disks, this.cables);
    scene.add(this.group);
    this.pose(0, 0);
  }

  pose(theta, alpha) {
    const tube = this.backbone.geometry.attributes.position.array;
    const normal = this.backbone.geometry.attributes.normal.array;
    const cable = this.cables.geometry.attributes.position.array;
    const perCable = 2 * (ARC_POINTS - 1) * 3; // floats per cable
    for (let k = 0; k < ARC_POINTS; k++) {
      arcFrame(theta, alpha, k / (ARC_POINTS - 1), frame.position, frame.quaternion);
      const { position: p, quaternion: q } = frame;
      for (let j = 0; j < TUBE_SIDES; j++) {
        offset.copy(SIDES[j]).applyQuaternion(q);
        const v = (k * TUBE_SIDES + j) * 3;
        normal[v] = offset.x; normal[v + 1] = offset.y; normal[v + 2] = offset.z;
        tube[v] = p.x + TUBE_RADIUS * offset.x; tube[v + 1] = p.y + TUBE_RADIUS * offset.y; tube[v + 2] = p.z + TUBE_RADIUS * offset.z;
      }
      // Cable i runs through hole i of every frame: frame k ends segment k − 1 and starts k.
      for (let i = 0; i < 4; i++) {
        offset.copy(HOLES[i]).applyQuaternion(q).add(p);
        if (k > 0) offset.toArray(cable, i * perCable + (2 * (k - 1) + 1) * 3);
        if (k + 1 < ARC_POINTS) offset.toArray(cable, i * perCable + 2 * k * 3);
      }
      if (k % ((ARC_POINTS - 1) / (DISKS - 1)) === 0) {
        this.disks.setMatrixAt((k * (DISKS - 1)) / (ARC_POINTS - 1), diskMatrix.compose(p, q, ONE));
      }
    }
    this.backbone.geometry.attributes.position.needsUpdate = true;
    this.backbone.geometry.attributes.normal.needsUpdate = true;
    this.cables.geometry.attributes.position.needsUpdate = true;
    this.disks.instanceMatrix.needsUpdate = true;
  }

  dispose(scene) {
    scene.remove(this.group);
    for (const o of [this.backbone, this.disks, this.cables]) o.geometry.dispose();
    this.disks.dispose();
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

// The two ways the view is drawn: "webgl" (three.js's WebGLRenderer) and "2d" (CanvasPainter,
// a 2-D canvas). The default is WebGL with a GPU and the 2-D canvas where WebGL runs in software,
// where a WebGL frame of this scene costs ~20 ms of CPU and a 2-D one a few (BENCHMARKS.md).
export const DRAWINGS = ["webgl", "2d"];

export class RobotView {
  // `drawing`: one of DRAWINGS; null starts with the 2-D canvas, and settleDrawing() (called
  // once the page is interactive) moves to WebGL if it has a GPU.
  constructor(canvas, drawing = null) {
    this.canvas = canvas;
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xf4f6fa);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.1, 1000);
    this.camera.up.set(0, 0, 1);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.5);
    sun.position.set(30, -40, 60);
    this.scene.add(sun);
    // The base: a plate under the first disk, and a grid on the z = 0 plane.
    const base = new THREE.Mesh(new THREE.BoxGeometry(10, 10, 1), new THREE.MeshStandardMaterial({ color: 0x555b66 }));
    base.position.z = -0.7;
    base.userData.under = true; // under everything else (for CanvasPainter)
    this.scene.add(base);
    const grid = new THREE.GridHelper(60, 12, 0xb0b8c4, 0xd6dbe3).rotateX(Math.PI / 2);
    grid.position.z = -1.2;
    grid.userData.under = true;
    this.scene.add(grid);
    this.robots = [];
    this.traces = [];
    this.reference = null;
    this.resizer = new ResizeObserver(() => this.resize());
    this.setDrawing(drawing ?? "2d");
    this.resetView();
    // Render on demand: only frames after a change (orbit, pose, path, size) are drawn.
    this.dirty = true;
    const loop = () => {
      requestAnimationFrame(loop);
      if (!this.dirty) return;
      this.dirty = false;
      this.renderer.render(this.scene, this.camera);
    };
    requestAnimationFrame(loop);
  }

  // Whether WebGL runs in software here: SwiftShader or llvmpipe (headless browsers, machines
  // without a GPU). Probed on first use: the probe takes a throwaway WebGL context (~25 ms of
  // the page's start in software, so it is not on the way to the first screen).
  get software() {
    this.softwareGl ??= isSoftwareGl();
    return this.softwareGl;
  }

  // The default drawing, once the page is up: WebGL where it has a GPU (with its shaders compiled
  // up front, warmUp), unless a drawing was chosen meanwhile (setDrawing from the page).
  // Returns the drawing.
  settleDrawing(colors) {
    if (this.chosen || this.software) return this.drawing;
    this.setDrawing("webgl");
    this.warmUp(colors);
    return this.drawing;
  }

  // Draws the view with WebGL or a 2-D canvas (DRAWINGS). A canvas keeps the kind of context
  // it was first given, so a change of drawing puts a fresh canvas (same id) in the old one's
  // place; the camera, the orbit and the scene carry over.
  setDrawing(drawing) {
    if (!DRAWINGS.includes(drawing)) throw new Error(`unknown drawing ${drawing}`);
    if (drawing === this.drawing) return;
    if (this.renderer) {
      const fresh = this.canvas.cloneNode(false);
      this.resizer.unobserve(this.canvas);
      this.canvas.replaceWith(fresh);
      this.canvas = fresh;
      this.renderer.dispose();
      this.renderer.forceContextLoss?.();
    }
    this.drawing = drawing;
    this.canvas.dataset.drawing = drawing;
    // WebGL: opaque (the scene has a background), so the compositor need not blend the canvas
    // over the page; no multisampling in software, which cannot afford it.
    this.renderer = drawing === "webgl"
      ? new THREE.WebGLRenderer({ canvas: this.canvas, antialias: !this.software, alpha: false })
      : new CanvasPainter(this.canvas);
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    const target = this.controls?.target.clone() ?? new THREE.Vector3(0, 0, 15);
    this.controls?.dispose();
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.maxPolarAngle = Math.PI / 2; // the camera stays above the floor the base stands on
    this.controls.target.copy(target);
    this.controls.update();
    this.controls.addEventListener("change", () => { this.dirty = true; });
    this.resizer.observe(this.canvas);
    this.resize();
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
    this.renderer.compile?.(this.scene, this.camera);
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

  // Shows step `k` of the replay, which may be fractional: poses from the log, θ and α
  // interpolated linearly between samples (exact on the ideal plant, whose joint angles move at
  // the constant rates the controller sets for each period; α along the shorter way round);
  // traces drawn up to the last sample reached.
  showStep(runs, k) {
    this.dirty = true;
    runs.forEach(({ columns: { theta, alpha } }, i) => {
      const last = theta.length - 1;
      if (last < 0) return;
      const j = Math.max(0, Math.min(Math.floor(k), last));
      const next = Math.min(j + 1, last);
      const f = Math.min(Math.max(k - j, 0), 1);
      const turn = Math.atan2(Math.sin(alpha[next] - alpha[j]), Math.cos(alpha[next] - alpha[j]));
      this.robots[i]?.pose(theta[j] + f * (theta[next] - theta[j]), alpha[j] + f * turn);
      this.traces[i]?.geometry.setDrawRange(0, j + 1);
    });
  }

  // Live poses while the worker runs: states are [x, y, z, θ, α] per robot. At most 20 times
  // a second (10 with WebGL in software) to leave the main thread free.
  showStates(states) {
    const now = performance.now();
    if (now - (this.lastLive ?? 0) < (this.drawing === "webgl" && this.software ? 100 : 50)) return;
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
