// The swarm of one control step, drawn on a 2-D canvas: every particle of a QPSO or PSO solve
// in the space of the first control move (Δθ̇, Δα̇), inside the box the bounds allow, with the
// global best P_g and (QPSO) mbest, animated generation by generation. The traces come from the
// worker (JsExperiment.stepTraced, the core's SwarmTrace); the view asks for a new one at the
// end of each animation loop, or at once when the step shown is changed by hand.

const LOOP_HOLD_MS = 900; // the last generation stays this long before the next loop
const BACKGROUND = "#ffffff";

// The animation's length for G generations: 20 generations a second, between 1 and 3 s.
const loopMs = (generations) => 1000 * Math.min(3, Math.max(1, generations / 20));

export class SwarmView {
  // `request(controller, step, id)` asks the worker for a trace (step null: the running
  // experiment's next step); the reply, with the same id, goes to `show`.
  constructor(canvas, status, select, zoom, request) {
    this.canvas = canvas;
    this.zoom = zoom; // checkbox: fit the view to the particles instead of the box
    this.status = status;
    this.select = select;
    this.request = request;
    this.trace = null; // {controller, step, trace: {dim, particles, generations, lower, …}}
    this.wanted = null; // the step to show next (null: the live run's latest)
    this.colors = {};
    this.period = 0;
    this.pending = null; // the id of the request on its way
    this.requests = 0;
    this.drawn = -1; // generation on the canvas
    this.select.addEventListener("change", () => this.refresh());
    this.zoom.addEventListener("change", () => this.draw(this.drawn));
    new ResizeObserver(() => { this.size(); if (this.still) this.drawStill(); else this.draw(this.drawn); }).observe(canvas);
    this.size();
    this.reset();
  }

  // No experiment: an illustration of what will be shown, and how to get the real thing.
  reset() {
    this.select.replaceChildren();
    this.select.disabled = true;
    this.clear("Before a run, an illustration: press Run with qpso-mpc, pso-mpc or qpso-nmpc to see the particles of each step here.");
    this.still = true;
    this.drawStill();
  }

  // A still of a swarm converging (an illustration, not a computed trace): the box of the
  // first move, scattered particles drawn lighter the earlier their generation, the best.
  drawStill() {
    const ctx = this.canvas.getContext("2d");
    const W = this.canvas.width, H = this.canvas.height;
    if (!W || !H) return;
    this.canvas.dataset.still = "true";
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = BACKGROUND;
    ctx.fillRect(0, 0, W, H);
    const r = this.ratio || 1, pad = 28 * r;
    ctx.strokeStyle = "#9aa3b2";
    ctx.lineWidth = r;
    ctx.strokeRect(pad, pad / 2, W - 1.5 * pad, H - 1.5 * pad);
    ctx.fillStyle = "#5b6475";
    ctx.font = `${11 * r}px system-ui, sans-serif`;
    ctx.fillText("Δθ̇ (first move)", W / 2 - 40 * r, H - 6 * r);
    ctx.save();
    ctx.translate(12 * r, H / 2 + 40 * r);
    ctx.rotate(-Math.PI / 2);
    ctx.fillText("Δα̇", 0, 0);
    ctx.restore();
    // A fixed pseudo-random scatter contracting onto the best.
    let seed = 7;
    const rand = () => ((seed = (seed * 16807) % 2147483647) / 2147483647);
    const bx = pad + 0.62 * (W - 1.5 * pad), by = pad / 2 + 0.4 * (H - 1.5 * pad);
    for (const [spread, alpha] of [[0.45, 0.25], [0.2, 0.5], [0.06, 0.9]]) {
      ctx.fillStyle = `rgba(31, 119, 180, ${alpha})`;
      for (let i = 0; i < 30; i++) {
        const x = bx + (rand() - 0.5) * 2 * spread * (W - 1.5 * pad);
        const y = by + (rand() - 0.5) * 2 * spread * (H - 1.5 * pad);
        ctx.beginPath();
        ctx.arc(Math.min(W - pad / 2, Math.max(pad, x)), Math.min(H - pad, Math.max(pad / 2, y)), 2.5 * r, 0, 2 * Math.PI);
        ctx.fill();
      }
    }
    ctx.strokeStyle = "#1d2330";
    ctx.lineWidth = 2 * r;
    ctx.beginPath();
    ctx.arc(bx, by, 7 * r, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.fillStyle = "#1d2330";
    ctx.fillText("illustration: the swarm contracts onto its best, P_g", pad + 4 * r, pad / 2 + 14 * r);
  }

  // The swarm controllers of a new experiment (colours by name) and its sampling period.
  setControllers(controllers, colors, period) {
    this.colors = colors;
    this.period = period;
    const chosen = this.select.value; // kept if the new experiment has it
    this.select.replaceChildren(...controllers.map((c) => new Option(c, c, false, c === chosen)));
    this.select.disabled = controllers.length < 2;
    this.clear(controllers.length ? "waiting for the first step…" : "MPC solves its QP exactly: there is no swarm to show.");
  }

  clear(message) {
    this.still = false;
    delete this.canvas.dataset.still;
    this.trace = null;
    this.pending = null; // a late reply belongs to the previous experiment
    this.again = false;
    this.drawn = -1;
    this.started = 0;
    delete this.canvas.dataset.particles;
    const ctx = this.canvas.getContext("2d");
    ctx.fillStyle = BACKGROUND;
    ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
    this.status.textContent = message;
  }

  // Follows the step shown in the 3D view (null: the live run). By hand (`now`), the trace is
  // fetched at once; during a replay, at the end of the current loop.
  follow(step, now = false) {
    this.wanted = step;
    if (now || !this.trace) this.fetch();
  }

  // Fetches the wanted step again (e.g. for another controller).
  refresh() {
    this.fetch(true);
  }

  fetch(force = false) {
    const controller = this.select.value;
    if (!controller) return;
    if (this.pending) { this.again = true; return; }
    if (!force && this.trace && this.wanted !== null && this.trace.step === this.wanted && this.trace.controller === controller) {
      this.restart();
      return;
    }
    this.pending = ++this.requests;
    this.request(controller, this.wanted, this.pending);
  }

  // A trace from the worker: {id, controller, step, trace} (trace null past the end).
  show(message) {
    if (message.id !== this.pending) return;
    this.pending = null;
    if (message.trace?.particles) {
      this.trace = message;
      const { particles, generations } = message.trace;
      Object.assign(this.canvas.dataset, { controller: message.controller, step: message.step, particles, generations });
      delete this.canvas.dataset.generation; // set when drawn
    }
    // Past the end (no trace), the last one shown loops on.
    if (this.trace) this.restart();
    if (this.again) {
      this.again = false;
      this.fetch();
    }
  }

  restart() {
    this.started = performance.now();
    this.drawn = -1;
    if (!this.animating) {
      this.animating = true;
      requestAnimationFrame((now) => this.tick(now));
    }
  }

  tick(now) {
    if (!this.trace) { this.animating = false; return; }
    const { generations } = this.trace.trace;
    const elapsed = now - this.started;
    const length = loopMs(generations);
    const g = Math.min(generations - 1, Math.floor((elapsed / length) * generations));
    if (g !== this.drawn) this.draw(g);
    if (elapsed > length + LOOP_HOLD_MS) {
      // The loop is over: show the step wanted now (or the same one again).
      this.animating = false;
      this.fetch();
      return;
    }
    requestAnimationFrame((t) => this.tick(t));
  }

  size() {
    const ratio = Math.min(window.devicePixelRatio || 1, 2);
    const w = Math.round(this.canvas.clientWidth * ratio);
    const h = Math.round(this.canvas.clientHeight * ratio);
    if (w && h && (this.canvas.width !== w || this.canvas.height !== h)) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    this.ratio = ratio;
  }

  // Draws generation g of the trace.
  draw(g) {
    if (!this.trace || g < 0) return;
    this.drawn = g;
    const { controller, step } = this.trace;
    const t = this.trace.trace;
    const { dim, particles: n, lower, upper } = t;
    const ctx = this.canvas.getContext("2d");
    const r = this.ratio;
    const W = this.canvas.width, H = this.canvas.height;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = BACKGROUND;
    ctx.fillRect(0, 0, W, H);
    const xs = t.positions.subarray((g * dim) * n, (g * dim + 1) * n);
    const ys = t.positions.subarray((g * dim + 1) * n, (g * dim + 2) * n);
    // The range shown: the box, or (zoomed) the middle 90% of this generation's particles with
    // P_g and mbest (QPSO's long jumps, ln(1/u), throw a few far out: they are clipped); with a
    // margin, mapped onto the plot area (left and bottom leave room for the labels).
    const zoomed = this.zoom.checked;
    const range = (d, values) => {
      if (!zoomed) return [lower[d], upper[d]];
      const sorted = Float64Array.from(values).sort();
      const at = (q) => sorted[Math.min(sorted.length - 1, Math.floor(q * sorted.length))];
      const [best, mean] = [t.leader[g * dim + d], t.meanBest[g * dim + d]];
      let lo = Math.min(at(0.05), best, mean), hi = Math.max(at(0.95), best, mean);
      const widen = 0.15 * (hi - lo);
      lo = Math.max(lower[d], lo - widen);
      hi = Math.min(upper[d], hi + widen);
      const least = 1e-6 * (upper[d] - lower[d]); // a converged swarm still spans something
      if (hi - lo < least) { const mid = (lo + hi) / 2; lo = mid - least / 2; hi = mid + least / 2; }
      return [lo, hi];
    };
    const [xl, xh] = range(0, xs);
    const [yl, yh] = range(1, ys);
    const pad = (lo, hi) => { const p = 0.08 * (hi - lo || 1); return [lo - p, hi + p]; };
    const [x0, x1] = pad(xl, xh);
    const [y0, y1] = pad(yl, yh);
    const m = { left: 46 * r, right: 10 * r, top: 10 * r, bottom: 34 * r };
    const X = (v) => m.left + ((v - x0) / (x1 - x0)) * (W - m.left - m.right);
    const Y = (v) => H - m.bottom - ((v - y0) / (y1 - y0)) * (H - m.top - m.bottom);
    const label = (v) => (zoomed ? v.toPrecision(3) : v.toFixed(2));
    ctx.save();
    ctx.beginPath();
    ctx.rect(m.left, m.top, W - m.left - m.right, H - m.top - m.bottom);
    ctx.clip();
    ctx.fillStyle = "#f4f7fb";
    ctx.fillRect(X(lower[0]), Y(upper[1]), X(upper[0]) - X(lower[0]), Y(lower[1]) - Y(upper[1]));
    ctx.strokeStyle = "#5b6475";
    ctx.lineWidth = r;
    ctx.strokeRect(X(lower[0]), Y(upper[1]), X(upper[0]) - X(lower[0]), Y(lower[1]) - Y(upper[1]));
    // Zero lines: no change of the previous control.
    ctx.setLineDash([4 * r, 3 * r]);
    ctx.strokeStyle = "#b0b8c4";
    ctx.beginPath();
    if (lower[0] < 0 && upper[0] > 0) { ctx.moveTo(X(0), Y(lower[1])); ctx.lineTo(X(0), Y(upper[1])); }
    if (lower[1] < 0 && upper[1] > 0) { ctx.moveTo(X(lower[0]), Y(0)); ctx.lineTo(X(upper[0]), Y(0)); }
    ctx.stroke();
    ctx.setLineDash([]);
    // The global best's path so far.
    ctx.strokeStyle = "rgba(29, 35, 48, 0.45)";
    ctx.beginPath();
    for (let k = 0; k <= g; k++) {
      const px = X(t.leader[k * dim]), py = Y(t.leader[k * dim + 1]);
      if (k) ctx.lineTo(px, py); else ctx.moveTo(px, py);
    }
    ctx.stroke();
    // The particles of generation g.
    ctx.fillStyle = this.colors[controller] ?? "#1f77b4";
    ctx.globalAlpha = 0.75;
    ctx.beginPath();
    const dot = 2.6 * r;
    for (let i = 0; i < n; i++) {
      ctx.moveTo(X(xs[i]) + dot, Y(ys[i]));
      ctx.arc(X(xs[i]), Y(ys[i]), dot, 0, 2 * Math.PI);
    }
    ctx.fill();
    ctx.globalAlpha = 1;
    // mbest (QPSO: what the jumps scale with) and the global best.
    const qpso = !Number.isNaN(t.eta[0]);
    if (qpso) {
      const mx = X(t.meanBest[g * dim]), my = Y(t.meanBest[g * dim + 1]), s = 6 * r;
      ctx.strokeStyle = "#9467bd";
      ctx.lineWidth = 2 * r;
      ctx.beginPath();
      ctx.moveTo(mx - s, my); ctx.lineTo(mx + s, my);
      ctx.moveTo(mx, my - s); ctx.lineTo(mx, my + s);
      ctx.stroke();
    }
    ctx.strokeStyle = "#1d2330";
    ctx.lineWidth = 2 * r;
    ctx.beginPath();
    ctx.arc(X(t.leader[g * dim]), Y(t.leader[g * dim + 1]), 6 * r, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.restore();
    // Axis labels: the ends of the range shown.
    ctx.fillStyle = "#333b4a";
    ctx.font = `${11 * r}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (const v of [xl, xh]) ctx.fillText(label(v), X(v), H - m.bottom + 4 * r);
    ctx.fillText("Δθ̇ (rad/s)", (X(xl) + X(xh)) / 2, H - m.bottom + 17 * r);
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (const v of [yl, yh]) ctx.fillText(label(v), m.left - 4 * r, Y(v));
    ctx.translate(12 * r, (Y(yl) + Y(yh)) / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.fillText("Δα̇ (rad/s)", 0, 0);
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    this.canvas.dataset.generation = g;
    this.canvas.dataset.drawn = n;
    const eta = t.eta[g];
    const time = this.period ? ` (t = ${(step * this.period).toFixed(2)} s)` : "";
    this.status.textContent = `${controller}, step ${step}${time}: generation ${g} of ${t.generations - 1}` +
      (qpso ? (Number.isNaN(eta) ? ", the last" : `, next η = ${eta.toFixed(3)}`) : "") +
      `, best cost ${t.leaderCost[g].toPrecision(4)}`;
  }
}
