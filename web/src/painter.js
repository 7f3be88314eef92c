// The 3D view drawn on a 2-D canvas: the same three.js scene, camera and poses as the WebGL
// renderer, but painted by this file — vertices projected by the camera, faces flat-shaded and
// painted back to front (the painter's algorithm). RobotView uses it where WebGL runs in
// software (SwiftShader or llvmpipe: headless browsers, machines or VMs without a GPU), where
// a WebGL frame of this scene costs about 20 ms of CPU and the page cannot hold 60 fps; a 2-D
// canvas frame costs a few. It implements the part of THREE.WebGLRenderer's interface that
// RobotView calls: setPixelRatio, setSize, render, dispose.
//
// What it paints: objects flagged `userData.under` (the grid, the base plate) first, in scene
// order; then everything else sorted by distance from the camera — the robots (objects with
// `userData.robot`: their tube faces, disks and cables), other meshes' faces, and lines
// (the reference and the traces) cut into short pieces so that each sorts where it is.
import * as THREE from "three";

const LIGHT = new THREE.Vector3(30, -40, 60).normalize(); // the scene's directional light
const LEVELS = 32; // shading levels per colour (each a cached fillStyle string)
const NEAR = 0.5; // cm: points closer to the camera than this are not drawn
const ARC_STEP = 2; // tube faces span this many of the robot's arc frames
const CHUNK = 4; // segments per sorted piece of a cable or path
const GHOST_ALPHA = 0.45;

// Scratch objects (no allocation per frame).
const viewProjection = new THREE.Matrix4();
const mvp = new THREE.Matrix4();
const eye = new THREE.Vector3();
const normalMatrix = new THREE.Matrix3();
const v = new THREE.Vector3();
const n = new THREE.Vector3();
const colour = new THREE.Color();
const corners = new Int32Array(4); // vertex indices of a tube face
const triangle = new Int32Array(3); // vertex indices of a mesh's triangle
const centre = new THREE.Vector3();
// The segments of a LineSegments geometry grouped by colour, per geometry (the grid is static).
const segmentsByColour = new WeakMap();

export class CanvasPainter {
  constructor(canvas) {
    this.domElement = canvas;
    this.ctx = canvas.getContext("2d", { alpha: false });
    if (!this.ctx) throw new Error("this canvas has no 2-D context (it already has a WebGL one)");
    this.pixelRatio = 1;
    this.items = []; // reused item objects; the first `count` are this frame's
    this.count = 0;
    this.order = []; // this frame's items, sorted far to near
    this.points = new Float32Array(16384); // screen x, y of every item's points
    this.used = 0; // floats of `points` in use
    this.styles = new Map(); // shaded colour → "rgb(…)"
    this.solids = new Map(); // colour → "#rrggbb"
  }

  setPixelRatio(ratio) {
    this.pixelRatio = ratio;
  }

  setSize(width, height) {
    this.domElement.width = Math.max(1, Math.round(width * this.pixelRatio));
    this.domElement.height = Math.max(1, Math.round(height * this.pixelRatio));
  }

  dispose() {}

  // Paints `scene` as seen by the perspective `camera`.
  render(scene, camera) {
    const { ctx, domElement: canvas } = this;
    scene.updateMatrixWorld();
    if (camera.parent === null) camera.updateMatrixWorld();
    viewProjection.multiplyMatrices(camera.projectionMatrix, camera.matrixWorldInverse);
    eye.setFromMatrixPosition(camera.matrixWorld);
    this.halfWidth = canvas.width / 2;
    this.halfHeight = canvas.height / 2;
    this.count = 0;
    this.used = 0;

    ctx.globalAlpha = 1;
    ctx.setLineDash([]);
    ctx.lineJoin = "round";
    ctx.lineCap = "round";
    ctx.fillStyle = scene.background?.isColor ? `#${scene.background.getHexString()}` : "#ffffff";
    ctx.fillRect(0, 0, canvas.width, canvas.height);

    // The layer under everything, painted at once in scene order.
    for (const object of scene.children) {
      if (!object.visible || !object.userData.under) continue;
      this.collect(object);
      this.paint(this.items, this.count);
      this.count = 0;
      this.used = 0;
    }
    // The rest, far to near.
    for (const object of scene.children) if (object.visible && !object.userData.under) this.collect(object);
    const order = this.order;
    order.length = this.count;
    for (let i = 0; i < this.count; i++) order[i] = this.items[i];
    order.sort((a, b) => b.depth - a.depth);
    this.paint(order, order.length);
  }

  // Adds the items of `object` (and of its children) to this frame's list.
  collect(object) {
    if (!object.visible) return;
    if (object.userData.robot) {
      this.robot(object.userData.robot);
      return;
    }
    if (object.isLineSegments) this.segments(object);
    else if (object.isLine) this.polyline(object);
    else if (object.isMesh) this.mesh(object);
    for (const child of object.children) this.collect(child);
  }

  // ---- items -----------------------------------------------------------------------------

  // A new item whose points follow in `points`; null (and nothing added) if a point is behind
  // the near plane.
  item(kind, style, alpha, width, dash) {
    if (this.count === this.items.length) this.items.push({});
    const it = this.items[this.count];
    it.kind = kind; // "fill" (a face), "line" (a polyline) or "disk" (a face with an outline)
    it.style = style;
    it.alpha = alpha;
    it.width = width;
    it.dash = dash; // a line's dash pattern; a disk's rim style
    it.start = this.used;
    it.n = 0;
    it.depth = 0;
    it.behind = false;
    return it;
  }

  // Projects the world point (x, y, z) by `mvp` and appends it to item `it`.
  point(it, x, y, z) {
    const e = mvp.elements;
    const w = e[3] * x + e[7] * y + e[11] * z + e[15];
    if (w < NEAR) it.behind = true;
    if (this.used + 2 > this.points.length) {
      const grown = new Float32Array(this.points.length * 2);
      grown.set(this.points);
      this.points = grown;
    }
    this.points[this.used++] = ((e[0] * x + e[4] * y + e[8] * z + e[12]) / w + 1) * this.halfWidth;
    this.points[this.used++] = (1 - (e[1] * x + e[5] * y + e[9] * z + e[13]) / w) * this.halfHeight;
    it.depth += w;
    it.n++;
  }

  // Keeps item `it` (its depth the mean of its points') unless a point was behind the camera.
  keep(it) {
    if (it.behind || it.n === 0) {
      this.used = it.start;
      return;
    }
    it.depth /= it.n;
    this.count++;
  }

  // The fill style of colour `hex` (sRGB 0xrrggbb) lit from world normal (nx, ny, nz): the scene's hemisphere
  // light (sky above, ground below) plus its directional light, in LEVELS steps.
  shade(hex, nx, ny, nz) {
    const lit = 0.55 + 0.15 * nz + 0.45 * Math.max(0, nx * LIGHT.x + ny * LIGHT.y + nz * LIGHT.z);
    const level = Math.max(0, Math.min(LEVELS - 1, Math.round((lit / 1.15) * (LEVELS - 1))));
    const key = hex * LEVELS + level;
    let style = this.styles.get(key);
    if (!style) {
      const k = (level / (LEVELS - 1)) * 1.15;
      const c = (shift) => Math.min(255, Math.round(((hex >> shift) & 255) * k));
      style = `rgb(${c(16)},${c(8)},${c(0)})`;
      this.styles.set(key, style);
    }
    return style;
  }

  // The fill or stroke style of colour `hex` (sRGB 0xrrggbb), unshaded.
  solid(hex) {
    let style = this.solids.get(hex);
    if (!style) {
      style = `#${hex.toString(16).padStart(6, "0")}`;
      this.solids.set(hex, style);
    }
    return style;
  }

  // A robot (scene.js's Robot): its tube's faces that face the camera, its disks and its cables.
  robot(robot) {
    const { arcPoints, sides, cableColors } = robot.shape;
    const alpha = robot.ghost ? GHOST_ALPHA : 1;
    const ratio = this.pixelRatio;
    mvp.copy(viewProjection); // the robot's vertices are in world coordinates
    const p = robot.backbone.geometry.attributes.position.array;
    const nr = robot.backbone.geometry.attributes.normal.array;
    for (let k = 0; k < arcPoints - 1; k += ARC_STEP) {
      const k2 = Math.min(k + ARC_STEP, arcPoints - 1);
      for (let j = 0; j < sides; j++) {
        const next = (j + 1) % sides;
        corners[0] = k * sides + j; corners[1] = k * sides + next; corners[2] = k2 * sides + next; corners[3] = k2 * sides + j;
        n.set(0, 0, 0);
        v.set(0, 0, 0);
        for (const c of corners) {
          n.x += nr[3 * c]; n.y += nr[3 * c + 1]; n.z += nr[3 * c + 2];
          v.x += p[3 * c]; v.y += p[3 * c + 1]; v.z += p[3 * c + 2];
        }
        n.normalize();
        v.multiplyScalar(0.25);
        if (n.dot(v.sub(eye).negate()) <= 0) continue; // faces away from the camera
        const it = this.item("fill", this.shade(robot.color, n.x, n.y, n.z), alpha, 0, null);
        for (const c of corners) this.point(it, p[3 * c], p[3 * c + 1], p[3 * c + 2]);
        this.keep(it);
      }
    }
    // The disks: circles in the planes of their instance matrices, seen from the lit side.
    const m = robot.disks.instanceMatrix.array;
    const tint = robot.disks.instanceColor?.array;
    const radius = robot.shape.diskRadius;
    for (let d = 0; d < robot.disks.count; d++) {
      const e = 16 * d;
      const cx = m[e + 12], cy = m[e + 13], cz = m[e + 14];
      n.set(m[e + 8], m[e + 9], m[e + 10]);
      if (n.dot(v.set(eye.x - cx, eye.y - cy, eye.z - cz)) < 0) n.negate();
      colour.setRGB(tint ? tint[3 * d] : 1, tint ? tint[3 * d + 1] : 1, tint ? tint[3 * d + 2] : 1);
      const hex = colour.getHex();
      const it = this.item("disk", this.shade(hex, n.x, n.y, n.z), alpha, ratio, this.shade(hex, 0, 0, -1));
      for (let s = 0; s < 20; s++) {
        const a = (2 * Math.PI * s) / 20, cs = radius * Math.cos(a), sn = radius * Math.sin(a);
        this.point(it, cx + cs * m[e] + sn * m[e + 4], cy + cs * m[e + 1] + sn * m[e + 5], cz + cs * m[e + 2] + sn * m[e + 6]);
      }
      this.keep(it);
    }
    // The cables: each a run of segments (vertex pairs), cut into pieces of CHUNK segments.
    const q = robot.cables.geometry.attributes.position.array;
    const perCable = 2 * (arcPoints - 1);
    cableColors.forEach((hex, i) => {
      const style = this.solid(hex);
      for (let s = 0; s < arcPoints - 1; s += CHUNK) {
        const it = this.item("line", style, alpha, 1.5 * ratio, null);
        const end = Math.min(s + CHUNK, arcPoints - 1);
        for (let t = s; t <= end; t++) {
          const vtx = i * perCable + (t < arcPoints - 1 ? 2 * t : 2 * t - 1);
          this.point(it, q[3 * vtx], q[3 * vtx + 1], q[3 * vtx + 2]);
        }
        this.keep(it);
      }
    });
  }

  // A THREE.Line (a path): its drawn range, cut into pieces of 2·CHUNK segments.
  polyline(line) {
    const position = line.geometry.attributes.position;
    const from = line.geometry.drawRange.start;
    const to = Math.min(position.count, from + line.geometry.drawRange.count);
    if (to - from < 2) return;
    mvp.multiplyMatrices(viewProjection, line.matrixWorld);
    const material = line.material;
    const style = this.solid(material.color.getHex());
    const alpha = material.transparent ? material.opacity : 1;
    const dash = material.isLineDashedMaterial ? [6 * this.pixelRatio, 4 * this.pixelRatio] : null;
    const width = (dash ? 1.5 : 2) * this.pixelRatio;
    const a = position.array;
    for (let s = from; s < to - 1; s += 2 * CHUNK) {
      const it = this.item("line", style, alpha, width, dash);
      const end = Math.min(s + 2 * CHUNK, to - 1);
      for (let t = s; t <= end; t++) this.point(it, a[3 * t], a[3 * t + 1], a[3 * t + 2]);
      this.keep(it);
    }
  }

  // THREE.LineSegments (the grid): one item per colour, all its segments in one path.
  segments(lines) {
    mvp.multiplyMatrices(viewProjection, lines.matrixWorld);
    const a = lines.geometry.attributes.position.array;
    let byColour = segmentsByColour.get(lines.geometry);
    if (!byColour) {
      const c = lines.geometry.attributes.color?.array;
      byColour = new Map();
      for (let s = 0; s + 1 < a.length / 3; s += 2) {
        const hex = c ? colour.setRGB(c[3 * s], c[3 * s + 1], c[3 * s + 2]).getHex() : lines.material.color.getHex();
        if (!byColour.has(hex)) byColour.set(hex, []);
        byColour.get(hex).push(s);
      }
      for (const [hex, starts] of byColour) byColour.set(hex, { style: `#${colour.setHex(hex).getHexString()}`, starts });
      segmentsByColour.set(lines.geometry, byColour);
    }
    for (const { style, starts } of byColour.values()) {
      const it = this.item("segments", style, 1, this.pixelRatio, null);
      for (const s of starts) {
        this.point(it, a[3 * s], a[3 * s + 1], a[3 * s + 2]);
        this.point(it, a[3 * s + 3], a[3 * s + 4], a[3 * s + 5]);
      }
      this.keep(it);
    }
  }

  // A mesh other than a robot (the base plate): its triangles that face the camera.
  mesh(mesh) {
    const geometry = mesh.geometry;
    const p = geometry.attributes.position;
    const nrm = geometry.attributes.normal;
    if (!p || !nrm || mesh.isInstancedMesh) return;
    mvp.multiplyMatrices(viewProjection, mesh.matrixWorld);
    normalMatrix.getNormalMatrix(mesh.matrixWorld);
    const hex = mesh.material.color?.getHex() ?? 0xffffff;
    const alpha = mesh.material.transparent ? mesh.material.opacity : 1;
    const index = geometry.index?.array;
    const triangles = (index ? index.length : p.count) / 3;
    for (let t = 0; t < triangles; t++) {
      for (let c = 0; c < 3; c++) triangle[c] = index ? index[3 * t + c] : 3 * t + c;
      n.set(0, 0, 0);
      centre.set(0, 0, 0);
      for (const i of triangle) {
        n.x += nrm.getX(i); n.y += nrm.getY(i); n.z += nrm.getZ(i);
        centre.x += p.getX(i); centre.y += p.getY(i); centre.z += p.getZ(i);
      }
      n.applyMatrix3(normalMatrix).normalize();
      centre.multiplyScalar(1 / 3).applyMatrix4(mesh.matrixWorld);
      if (n.dot(v.copy(eye).sub(centre)) <= 0) continue;
      const it = this.item("fill", this.shade(hex, n.x, n.y, n.z), alpha, 0, null);
      for (const i of triangle) this.point(it, p.getX(i), p.getY(i), p.getZ(i));
      this.keep(it);
    }
  }

  // ---- painting --------------------------------------------------------------------------

  // Paints the first `count` of `items`.
  paint(items, count) {
    const { ctx, points } = this;
    let alpha = 1;
    ctx.globalAlpha = 1;
    for (let k = 0; k < count; k++) {
      const it = items[k];
      if (it.alpha !== alpha) ctx.globalAlpha = alpha = it.alpha;
      const s = it.start;
      ctx.beginPath();
      if (it.kind === "segments") {
        for (let i = 0; i < it.n; i += 2) {
          ctx.moveTo(points[s + 2 * i], points[s + 2 * i + 1]);
          ctx.lineTo(points[s + 2 * i + 2], points[s + 2 * i + 3]);
        }
      } else {
        ctx.moveTo(points[s], points[s + 1]);
        for (let i = 1; i < it.n; i++) ctx.lineTo(points[s + 2 * i], points[s + 2 * i + 1]);
      }
      if (it.kind === "fill" || it.kind === "disk") {
        ctx.closePath();
        ctx.fillStyle = it.style;
        ctx.fill();
        // Solid faces are stroked in their own colour too, so that no seam shows between them.
        ctx.strokeStyle = it.kind === "disk" ? it.dash : it.style; // a disk's rim: a darker shade
        ctx.lineWidth = it.kind === "disk" ? it.width : this.pixelRatio;
        if (it.kind === "disk" || it.alpha === 1) ctx.stroke();
      } else {
        ctx.strokeStyle = it.style;
        ctx.lineWidth = it.width;
        if (it.dash) ctx.setLineDash(it.dash);
        ctx.stroke();
        if (it.dash) ctx.setLineDash([]);
      }
    }
    ctx.globalAlpha = 1;
  }
}
