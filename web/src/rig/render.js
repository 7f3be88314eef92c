// The Rig panel drawn from its state (state.js), at most every DRAW_MS (the plot every
// PLOT_MS): the connection, who is operator, the e-stop, the run's status against the
// prediction, commissioning, the E-STOP bar, the two robots in the 3D view and the plot of the
// tracking error, measured against predicted; the devices and the latest stop are health.js's.
import uPlot from "uplot";
import { rig, panel, DRAW_MS, PLOT_MS, RIG_COLOR, PREDICTED_COLOR } from "./state.js";
import { $, fmt, setText } from "./dom.js";
import { drawHealth } from "./health.js";

export function setError(message) {
  rig.lastError = message;
  if (message) {
    rig.errors.push({ at: Date.now(), message });
    if (rig.errors.length > 20) rig.errors.shift();
  }
  const el = $("rig-error");
  if (!el) return;
  el.textContent = message;
  el.hidden = !message;
}

export function queueDraw() {
  if (panel.drawQueued) return;
  panel.drawQueued = true;
  const wait = Math.max(0, DRAW_MS - (performance.now() - panel.lastDraw));
  setTimeout(() => requestAnimationFrame(() => { panel.drawQueued = false; draw(); }), wait);
}

export function draw() {
  panel.lastDraw = performance.now();
  const section = $("rig");
  if (!section || section.hidden) return;
  section.dataset.connection = rig.connection;
  section.dataset.role = rig.role;
  section.dataset.estop = String(rig.estop);
  const connection = {
    connecting: "connecting…",
    connected: `connected to ${rig.hello?.server ?? "the bridge"} (rig ${rig.hello?.rig?.kind ?? "?"})`,
    reconnecting: rig.reconnectInMs === null ? "reconnecting…" : `disconnected: reconnecting in ${Math.ceil(rig.reconnectInMs / 1000)} s…`,
    none: "no bridge",
  }[rig.connection];
  $("rig-connection").textContent = connection;
  $("rig-latency").textContent = rig.connection === "connected" && rig.rttMs !== null
    ? `round trip ${fmt(rig.rttMs)} ms${rig.ageMs !== null ? `, telemetry age ${fmt(rig.ageMs)} ms` : ""}`
    : "";
  const operator = rig.operator === null ? "nobody" : rig.operator === rig.clientId ? "you" : `client ${rig.operator}`;
  $("rig-who").textContent = rig.connection === "connected"
    ? `you are ${rig.role === "operator" ? "the operator" : "a viewer"} (client ${rig.clientId}); operator: ${operator}${rig.clients ? `; ${rig.clients} connected` : ""}`
    : "";
  const connected = rig.connection === "connected";
  for (const id of ["rig-take", "rig-release", "rig-run", "rig-stop", "rig-reset", "rig-estop", "rig-commission"]) $(id).disabled = !connected;
  $("rig-commission").hidden = !(rig.hello?.capabilities ?? []).includes("commission");
  $("rig-commission").disabled = !connected || rig.mode === "commission";
  $("rig-release").disabled = !connected || rig.role !== "operator";
  $("rig-estop-state").textContent = rig.estop
    ? `E-STOP latched${rig.estopInfo ? ` (by ${rig.estopInfo.by != null ? `client ${rig.estopInfo.by}` : "the bridge"}, actuators off in ${fmt(rig.estopInfo.latency_us, 0)} µs)` : ""}: the operator resets it`
    : connected ? "e-stop clear" : "";
  $("rig-estop-state").classList.toggle("latched", rig.estop);
  const reason = rig.estop && rig.estopReason ? `why: ${rig.estopReason}` : "";
  setText($("rig-estop-reason"), reason);
  $("rig-estop-reason").hidden = !reason;
  drawStatus();
  drawCommission();
  drawHealth();
  drawBar();
  drawRobots();
  if (performance.now() - panel.lastPlot >= PLOT_MS) drawPlot();
  else queueDraw();
}

function drawStatus() {
  const run = rig.run;
  const t = rig.telemetry;
  let text = rig.mode ? `mode ${rig.mode}` : "";
  if (rig.tip) text += `; tip (${rig.tip.map((v) => fmt(v)).join(", ")}) cm`;
  if (run) {
    text += `; run ${run.id}: step ${Math.min(run.k + 1, run.steps)} / ${run.steps}${run.status !== "running" ? ` (${run.status})` : ""}`;
    if (t?.run?.id === run.id) text += `, mean error ${fmt(t.run.mean_error_cm, 2)} cm`;
    const gap = predictionGap(run);
    if (gap !== null) text += `; measured − predicted tip: ${fmt(gap, 2)} cm`;
    else if (run.config && !run.predicted) text += "; predicting…";
  }
  if (rig.fault) text += `; fault: ${rig.fault}`;
  $("rig-status").textContent = text;
}

// Commissioning: its progress while it runs, then what it found or why it stopped; before it, a
// rig whose zeros are unknown says that it must be commissioned (the bridge refuses to move it).
function drawCommission() {
  const c = rig.commission;
  const bar = $("rig-commission-progress");
  const state = $("rig-commission-state");
  let text = "";
  let kind = "";
  if (rig.mode === "commission" && c?.progress) {
    const p = c.progress;
    bar.value = Math.max(0, Math.min(1, p.fraction ?? 0));
    const loads = Array.isArray(p.loads_a) ? `; loads ${p.loads_a.map((l) => fmt(l, 3)).join(", ")} A` : "";
    text = `Commissioning, ${String(p.stage).replace("_", " ")} (${fmt(100 * (p.fraction ?? 0), 0)} %): ${p.detail}${loads}`;
    kind = "progress";
  } else if (c?.done) {
    const r = c.done;
    const tilt = r.tilt ? `; IMU tilt ${fmt(r.tilt.tilt_deg, 2)}°${r.mounting_corrected ? " (corrected as its mounting)" : ""}` : "";
    const where = c.saved ? `stored in ${c.saved}${c.previous ? ` (the previous file kept as ${c.previous})` : ""}` : (c.notSaved ?? "not stored");
    text = `Commissioned in ${fmt(r.duration_s, 1)} s: zeros ${r.zeros.map((z) => fmt(z, 3)).join(", ")} turns, loads ${r.loads_a.map((l) => fmt(l, 3)).join(", ")} A${tilt}; ${where}.`;
    kind = "done";
  } else if (c?.failed) {
    text = `Commissioning stopped (${c.failed.code}): ${c.failed.reason}`;
    kind = "failed";
  } else if (rig.zeroKnown === false) {
    text = "The rig's zeros are unknown since power-up: commission it before jogging or running.";
    kind = "unknown";
  }
  bar.hidden = kind !== "progress";
  setText(state, text);
  state.hidden = !text;
  state.dataset.kind = kind;
}

// What the E-STOP bar's banner says, and its kind (data-banner): the lost connection, the
// latched e-stop and why, the devices at fault, the rig's last fault; "" when all is well.
function barBanner() {
  if (rig.connection !== "connected") {
    return ["disconnected", "Not connected to the bridge: this page cannot e-stop the rig until it reconnects. Use the rig's hardware stop."];
  }
  if (rig.estop) {
    const by = rig.estopInfo ? ` by ${rig.estopInfo.by != null ? `client ${rig.estopInfo.by}` : "the bridge"}` : "";
    return ["estop", `E-STOP latched${rig.estopReason ? `: ${rig.estopReason}` : by}. The operator resets it in the Rig panel.`];
  }
  const devices = Array.isArray(rig.health?.devices) ? rig.health.devices : [];
  const failing = devices.filter((d) => d.ok === false).map((d) => `${d.device}${d.fault ? ` (${d.fault})` : ""}`);
  if (failing.length) return ["fault", `FAULT: ${failing.join("; ")}`];
  if (rig.fault) return ["fault", `Fault: ${rig.fault}`];
  return ["", ""];
}

// The E-STOP bar: shown from the first hello on (while reconnecting too, its E-STOP disabled
// and the banner saying so), never from a static host.
function drawBar() {
  const bar = $("rig-bar");
  if (!bar) return;
  const shown = rig.connectedOnce && rig.connection !== "none";
  if (bar.hidden === shown) {
    bar.hidden = !shown;
    bar.pad?.();
  }
  if (!shown) return;
  const connected = rig.connection === "connected";
  const operator = rig.operator === null || rig.operator === undefined ? "none" : rig.operator === rig.clientId ? "you" : "other";
  if (bar.dataset.connection !== rig.connection) bar.dataset.connection = rig.connection;
  if (bar.dataset.estop !== String(rig.estop)) bar.dataset.estop = String(rig.estop);
  if (bar.dataset.operator !== operator) bar.dataset.operator = operator;
  $("rig-bar-estop").disabled = !connected;
  setText($("rig-bar-mode"), connected ? `mode: ${rig.mode ?? "—"}` : "disconnected");
  setText($("rig-bar-operator"), connected
    ? `operator: ${{ you: "you", other: `client ${rig.operator}`, none: "nobody" }[operator]}`
    : "");
  const [kind, text] = barBanner();
  const banner = $("rig-bar-banner");
  if (bar.dataset.banner !== kind) bar.dataset.banner = kind;
  setText(banner, text);
  if (banner.title !== text) banner.title = text;
  if (banner.hidden !== !text) {
    banner.hidden = !text;
    bar.pad?.();
  }
}

// The distance between the measured and predicted tips at the run's current step, cm.
function predictionGap(run) {
  const p = run.predicted;
  const tip = run.tips[run.k];
  if (!p || !tip || run.k >= p.x.length) return null;
  return Math.hypot(tip[0] - p.x[run.k], tip[1] - p.y[run.k], tip[2] - p.z[run.k]);
}

function drawRobots() {
  if (!panel.robots) return;
  if (rig.state) panel.robots.rig.pose(rig.state[3], rig.state[4]);
  const run = rig.run;
  const p = run?.predicted;
  if (p && run.status === "running" && p.theta.length) {
    const k = Math.min(run.k, p.theta.length - 1);
    panel.robots.predicted.pose(p.theta[k], p.alpha[k]);
  } else if (!p || run.status !== "running") {
    panel.robots.predicted.hide();
  }
}

// Measured against predicted tracking error over the run.
function drawPlot() {
  panel.lastPlot = performance.now();
  const run = rig.run;
  if (!run) return;
  const holder = $("rig-plot");
  const x = Array.from({ length: run.steps }, (_, k) => k * run.period);
  const predicted = run.predicted ? x.map((_, k) => run.predicted.error[k] ?? null) : x.map(() => null);
  const data = [x, run.measured.slice(), predicted];
  run.points = { measured: run.measured.filter((v) => v !== null).length, predicted: predicted.filter((v) => v !== null).length };
  if (!panel.plot) {
    holder.replaceChildren();
    panel.plot = new uPlot({
      title: `Run ${run.id}: tracking error, rig against the browser's prediction`,
      width: Math.max(280, holder.clientWidth || 600),
      height: 220,
      scales: { x: { time: false } },
      axes: [{ label: "time (s)" }, { label: "cm" }],
      series: [
        { label: "t (s)" },
        { label: "rig (measured)", stroke: RIG_COLOR, width: 1.5, spanGaps: true, points: { show: false } },
        { label: "browser (predicted)", stroke: PREDICTED_COLOR, width: 1.5, dash: [6, 4], points: { show: false } },
      ],
    }, data, holder);
  } else {
    panel.plot.setData(data);
  }
}
