// The plots (uPlot): tracking error, θ and α against their references, cable length changes
// and solver time, each over time, one series per controller.
import uPlot from "uplot";

// A plot's width: its holder's (plots resize with their container, down to a phone's).
const plotWidth = (holder) => Math.max(200, Math.floor(holder.clientWidth || 420));

// The q-quantile of sorted numbers (linear between ranks).
function quantile(sorted, q) {
  const at = (sorted.length - 1) * q;
  const lo = Math.floor(at);
  return sorted[lo] + (sorted[Math.min(lo + 1, sorted.length - 1)] - sorted[lo]) * (at - lo);
}

// The y range to show: the data's, unless a few values stretch it more than 3× beyond the
// 1st–99th percentile band (a first step's solver time, a transient), in which case the band
// with 10 % headroom; the values outside are then marked. Returns {min, max, clipped} or null
// (let uPlot choose).
export function robustRange(values) {
  const all = values.filter(Number.isFinite).sort((a, b) => a - b);
  if (all.length < 20) return null;
  const lo = all[0], hi = all[all.length - 1];
  const q1 = quantile(all, 0.01), q99 = quantile(all, 0.99);
  const band = q99 - q1;
  if (!(band > 0) || hi - lo <= 3 * band) return null;
  const pad = 0.1 * band;
  const min = lo < q1 - pad - band ? q1 - pad : Math.min(lo, q1 - pad);
  const max = hi > q99 + pad + band ? q99 + pad : Math.max(hi, q99 + pad);
  // Values that cannot be negative (errors, times) keep their axis at or above zero.
  return { min: lo >= 0 ? Math.max(min, 0) : min, max, clipped: true };
}

// A number for a note: 3 significant figures, grouped.
const short = (v) => new Intl.NumberFormat("en-US", { maximumSignificantDigits: 3 }).format(v);

// The values of `series` outside [min, max]: [{label, i, value}].
function outliers(series, range) {
  const out = [];
  for (const s of series) {
    s.values.forEach((v, i) => {
      if (Number.isFinite(v) && (v > range.max || v < range.min)) out.push({ label: s.label, i, value: v });
    });
  }
  return out;
}

// Builds one plot in `holder` from x values and series [{label, values, color, dash}]. The y
// axis is clipped to a robust range where a few outliers would flatten the rest: each value
// off the axis is marked with a triangle at the edge, and a note under the plot says how many
// and the most extreme.
function plot(holder, title, yLabel, x, series, unit = yLabel) {
  holder.replaceChildren();
  const width = plotWidth(holder);
  const range = robustRange(series.flatMap((s) => s.values));
  const off = range ? outliers(series, range) : [];
  const colorOf = Object.fromEntries(series.map((s) => [s.label, s.color]));
  const options = {
    title,
    width,
    height: 220,
    scales: { x: { time: false }, ...(range ? { y: { range: () => [range.min, range.max] } } : {}) },
    axes: [{ label: "time (s)" }, { label: yLabel }],
    series: [{ label: "t (s)" }, ...series.map((s) => ({
      label: s.label, stroke: s.color, width: 1.5, dash: s.dash, points: { show: false },
    }))],
    hooks: off.length ? {
      draw: [(u) => {
        const ctx = u.ctx;
        const size = 5 * devicePixelRatio;
        ctx.save();
        for (const o of off) {
          const px = u.valToPos(x[o.i], "x", true);
          const up = o.value > range.max;
          const py = up ? u.bbox.top + size : u.bbox.top + u.bbox.height - size;
          ctx.fillStyle = colorOf[o.label] ?? "#333";
          ctx.beginPath();
          ctx.moveTo(px, up ? py - size : py + size);
          ctx.lineTo(px - size, up ? py + size * 0.6 : py - size * 0.6);
          ctx.lineTo(px + size, up ? py + size * 0.6 : py - size * 0.6);
          ctx.closePath();
          ctx.fill();
        }
        ctx.restore();
      }],
    } : {},
  };
  const made = new uPlot(options, [x, ...series.map((s) => s.values)], holder);
  if (off.length) {
    const worst = off.reduce((a, b) => (Math.abs(b.value) > Math.abs(a.value) ? b : a));
    const note = document.createElement("p");
    note.className = "plot-note";
    note.dataset.outliers = String(off.length);
    note.textContent = `Axis clipped to ${short(range.min)}–${short(range.max)} ${unit}: `
      + `${off.length} ${off.length === 1 ? "value" : "values"} off the axis (▲ at the edge), `
      + `the most extreme ${short(worst.value)} ${unit} (${worst.label}, t = ${short(x[worst.i])} s).`;
    holder.append(note);
  }
  return made;
}

export class Plots {
  constructor(holders) {
    this.holders = holders; // {error, theta, alpha, cables, solver}: elements
    this.plots = {};
    this.resizer = new ResizeObserver(() => {
      for (const [name, p] of Object.entries(this.plots)) {
        const width = plotWidth(this.holders[name]);
        if (width !== p.width) p.setSize({ width, height: p.height });
      }
    });
    for (const h of Object.values(holders)) this.resizer.observe(h);
  }

  clear() {
    for (const p of Object.values(this.plots)) p.destroy();
    this.plots = {};
    for (const h of Object.values(this.holders)) h.replaceChildren();
  }

  // Draws every plot from finished (or paused) runs; colors[i] is run i's colour.
  draw(runs, colors) {
    this.clear();
    if (!runs.length) return;
    // The runs share a task and period, so the first run's time column serves all; a paused
    // run may be shorter, so cut every series to the shortest log.
    const n = Math.min(...runs.map((r) => r.columns.time.length));
    const cut = (a) => Array.from(a.subarray(0, n));
    const x = cut(runs[0].columns.time);
    const per = (column) => runs.map((r, i) => ({ label: r.controller, values: cut(r.columns[column]), color: colors[i] }));
    const ref = (column) => ({ label: "reference", values: cut(runs[0].columns[column]), color: "#333", dash: [6, 4] });
    this.plots.error = plot(this.holders.error, "Tracking error", "cm", x, per("error"));
    this.plots.theta = plot(this.holders.theta, "Bend θ", "rad", x, [ref("ref_theta"), ...per("theta")]);
    this.plots.alpha = plot(this.holders.alpha, "Bending plane α", "rad", x, [ref("ref_alpha"), ...per("alpha")]);
    const cableColors = ["#d62728", "#2ca02c", "#1f77b4", "#ff7f0e"];
    this.plots.cables = plot(this.holders.cables, `Cable length changes (${runs[0].controller})`, "cm", x,
      [1, 2, 3, 4].map((i) => ({ label: `Δl${i}`, values: cut(runs[0].columns[`dl${i}`]), color: cableColors[i - 1] })));
    this.plots.solver = plot(this.holders.solver, "Solver time per step", "µs", x, per("solver_time_us"));
  }

  // A PNG data URL of one plot's canvas (white background).
  png(name) {
    const p = this.plots[name];
    if (!p) return null;
    const src = p.ctx.canvas;
    const out = document.createElement("canvas");
    out.width = src.width;
    out.height = src.height;
    const ctx = out.getContext("2d");
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, out.width, out.height);
    ctx.drawImage(src, 0, 0);
    return out.toDataURL("image/png");
  }
}
