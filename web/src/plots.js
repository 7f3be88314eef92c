// The plots (uPlot): tracking error, θ and α against their references, cable length changes
// and solver time, each over time, one series per controller.
import uPlot from "uplot";

// A plot's width: its holder's (plots resize with their container, down to a phone's).
const plotWidth = (holder) => Math.max(200, Math.floor(holder.clientWidth || 420));

// Builds one plot in `holder` from x values and series [{label, values, color, dash}].
function plot(holder, title, yLabel, x, series) {
  holder.replaceChildren();
  const width = plotWidth(holder);
  const options = {
    title,
    width,
    height: 220,
    scales: { x: { time: false } },
    axes: [{ label: "time (s)" }, { label: yLabel }],
    series: [{ label: "t (s)" }, ...series.map((s) => ({
      label: s.label, stroke: s.color, width: 1.5, dash: s.dash, points: { show: false },
    }))],
  };
  return new uPlot(options, [x, ...series.map((s) => s.values)], holder);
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
