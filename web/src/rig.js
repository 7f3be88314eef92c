// The Rig panel: the page connected to a cdcr-bridge (docs/protocol.md). Shown only when the
// page is served by a bridge (its responses carry the `x-cdcr-bridge` header); from a static
// host the panel stays hidden. It shows the connection and its round-trip time, takes and
// releases the operator lease with the token, runs the page's current experiment on the rig
// while the browser simulates the same configuration in its own worker (prediction against
// measurement: a second robot in the 3D view and a plot), stops, e-stops (the button or
// Escape, for anyone) and resets the e-stop; it reconnects by itself with backoff. Below, what
// the rig's devices are doing: each device's state and silence, why the e-stop is latched, how
// the latest stop of the drives went (what each drive was sent, whether it confirmed), the
// rig's start-up notes and the bus frames nobody claimed. And, once connected, the E-STOP bar
// fixed to the bottom of the viewport (#rig-bar in index.html): the same E-STOP, the rig's mode,
// who is operator and a banner when the e-stop is latched, a device or the rig is at fault, or
// the connection is lost; wherever the visitor scrolls.
//
// State for the tests: window.cdcrRig.
import uPlot from "uplot";
import { addPanelRobot } from "./scene.js";
import { experimentWorker } from "./boot.js";

const PROTOCOL_VERSION = 1;
const RIG_COLOR = "#ff7f0e"; // the rig, measured (none of the controllers' colours)
const PREDICTED_COLOR = "#17becf"; // the browser's simulation of the same experiment
const HEARTBEAT_MS = 100; // while operator (rig-link.js): well under the bridge's 300 ms timeout
const ALIVE_MS = 100; // the page tells the link it is alive this often
const BACKOFF_MS = [500, 1000, 2000, 4000, 8000];
const DRAW_MS = 100; // redraw the robots and the texts at most this often
const PLOT_MS = 250; // and the plot
const SILENT_SHOWN_S = 0.05; // a device's silence is shown from this age on
const STOP_LEVELS = { quick_stop: "quick stop", disable: "disable", nmt_stop: "NMT stop" };
// What to do about a refusal, beside the bridge's reason.
const ERROR_HINTS = {
  zero_unknown: "Commission the rig first (Commission, below Jog): it tensions the cables and finds the straight pose.",
  too_slow: "The rig did not move: the bridge timed this controller on its own computer first. In the form above, a longer sampling period T, fewer particles N or iterations, or shorter horizons make its step fit.",
};

const $ = (id) => document.getElementById(id);

// The operator URL the bridge prints is `/?token=…`, a class link `/?code=…` (the class code a
// bridge on the lab network asks viewers for): take both out of the address before the page
// reads its query as a shared experiment (main.js), and so that Share never copies them. The
// code is kept for this tab (sessionStorage), so a reload still connects.
function takeFromAddress(name) {
  const params = new URLSearchParams(location.search);
  const found = params.get(name);
  if (found === null) return "";
  params.delete(name);
  const rest = params.toString();
  history.replaceState(null, "", `${location.pathname}${rest ? `?${rest}` : ""}${location.hash}`);
  return found;
}
const urlToken = takeFromAddress("token");
const classCode = (() => {
  const code = takeFromAddress("code");
  try {
    if (code) sessionStorage.setItem("cdcr-class-code", code);
    return code || sessionStorage.getItem("cdcr-class-code") || "";
  } catch { return code; }
})();

// A bridge URL with the class code, if there is one.
export function withCode(path) {
  const url = new URL(path, location.href);
  if (classCode) url.searchParams.set("code", classCode);
  return url;
}

const rig = {
  connection: "none", // none (no bridge) | connecting | connected | reconnecting
  clientId: null,
  hello: null,
  role: "viewer", // viewer | operator
  operator: null,
  estop: false,
  mode: null,
  rttMs: null, // last heartbeat round trip
  ageMs: null, // receipt − sent_at_ms of the last telemetry (one clock on loopback)
  telemetryCount: 0,
  state: null, // [x, y, z, θ, α] drawn for the rig: the truth where the rig reports it, else the estimate
  tip: null,
  run: null, // the run in the plot: {id, period, steps, measured: [], tips: [], predicted, config}
  lastError: "",
  errors: [], // the errors shown, newest last (at most 20): {at, message}
  estopReason: null, // why the e-stop is latched (hello, telemetry)
  notes: [], // what the rig's start-up found (hello, telemetry)
  health: null, // telemetry's health: {devices, faults, stop, foreign_frames, malformed_frames}
  stopReport: null, // the latest stop of the drives: {report, current (the rig still reports it), atUnixS}
  reconnectInMs: null,
  connectedOnce: false, // a hello was received: the E-STOP bar stays, through reconnections
  zeroKnown: null, // telemetry's zero_known: whether the rig's spool zeros are known (null: not said)
  commission: null, // the latest of commissioning: {progress} | {done, saved, previous, notSaved} | {failed: {code, reason}}
  log: [], // events received, newest last (at most 50)
};
window.cdcrRig = rig;

let link = null; // the worker holding the WebSocket (rig-link.js)
let open = false; // the socket is open
let attempt = 0; // failed connection attempts since the last hello
let nextId = 1;
const pending = new Map(); // id → {type, sentAt}
let options = null; // {view, experiment}
let robots = null; // {rig, predicted}
let plot = null;
let predictor = null; // the worker simulating the rig's experiment in the browser
let drawQueued = false;
let lastDraw = 0;
let lastPlot = 0;

// ---- start-up ----------------------------------------------------------------------------

// Shows the panel if the page is served by a bridge. `experiment()` returns the page's current
// experiment configuration object (or null, its problems shown by the page).
export async function initRig({ view, experiment }) {
  const section = $("rig");
  if (!section) return;
  options = { view, experiment };
  const version = await bridgeVersion();
  section.dataset.bridge = version === null ? "none" : String(version);
  if (version === null) return; // a static host: no panel
  build(section);
  if (version !== String(PROTOCOL_VERSION)) {
    setError(`This bridge speaks protocol ${version}; this page speaks ${PROTOCOL_VERSION}. Reload the page from the bridge.`);
    return;
  }
  robots = { rig: addPanelRobot(view, RIG_COLOR, false), predicted: addPanelRobot(view, PREDICTED_COLOR, true) };
  document.addEventListener("keydown", (e) => { if (e.key === "Escape") estop(); });
  link = new Worker(new URL("./rig-link.js", import.meta.url), { type: "module" });
  link.onmessage = ({ data }) => {
    if (data.type === "open") open = true;
    else if (data.type === "message") receive(data.message);
    else if (data.type === "rtt") { rig.rttMs = data.ms; queueDraw(); }
    else if (data.type === "closed") closed();
  };
  setInterval(alive, ALIVE_MS);
  connect();
}

// The bridge's protocol version from the page's own response headers, or null.
async function bridgeVersion() {
  if (!location.protocol.startsWith("http")) return null;
  try {
    const response = await fetch(location.href, { method: "HEAD", cache: "no-store" });
    return response.headers.get("x-cdcr-bridge");
  } catch {
    return null;
  }
}

function build(section) {
  section.hidden = false;
  section.innerHTML = `
    <h2 id="rig-title">Rig</h2>
    <div class="rig-grid">
      <div>
        <p class="rig-line"><output id="rig-connection" role="status">connecting…</output>
          <span id="rig-latency"></span></p>
        <p class="rig-line" id="rig-who"></p>
        <div class="buttons">
          <label>operator token <input id="rig-token" type="password" autocomplete="off" spellcheck="false"></label>
          <button id="rig-take" type="button">Take control</button>
          <button id="rig-release" type="button">Release</button>
        </div>
        <div class="buttons">
          <button id="rig-run" type="button">Run on rig</button>
          <button id="rig-stop" type="button">Stop</button>
          <button id="rig-reset" type="button">Reset e-stop</button>
        </div>
        <div class="buttons">
          <label>θ (rad) <input id="rig-jog-theta" type="number" step="0.05" min="0" value="0.5"></label>
          <label>α (rad) <input id="rig-jog-alpha" type="number" step="0.1" value="0"></label>
          <button id="rig-jog" type="button" title="Move to this bend at bounded rates">Jog</button>
        </div>
        <div class="buttons">
          <button id="rig-commission" type="button" title="Tension the cables pair by pair, find the spool zeros at the straight pose, check the IMU's tilt">Commission</button>
          <progress id="rig-commission-progress" max="1" value="0" aria-label="commissioning" hidden></progress>
        </div>
        <p class="rig-line" id="rig-commission-state" role="status" aria-live="polite" hidden></p>
        <div id="rig-error" role="alert" hidden></div>
      </div>
      <div>
        <button id="rig-estop" type="button" class="rig-estop" title="Escape also e-stops">E-STOP <small>(Esc)</small></button>
        <p class="rig-line" id="rig-estop-state"></p>
        <p class="rig-line" id="rig-estop-reason" hidden></p>
      </div>
      <div>
        <p class="rig-line" id="rig-status"></p>
        <p class="rig-line legend-inline"><span><i style="background:${RIG_COLOR}"></i>rig (measured)</span>
          <span><i style="background:${PREDICTED_COLOR}"></i>browser prediction</span></p>
      </div>
    </div>
    <div class="rig-health" id="rig-health" hidden>
      <div>
        <h3 id="rig-devices-title">Devices</h3>
        <ul id="rig-devices" class="rig-devices" aria-labelledby="rig-devices-title"></ul>
        <details id="rig-faults" hidden><summary>faults since the last enable (<span id="rig-faults-count">0</span>)</summary>
          <ol id="rig-faults-list"></ol></details>
        <details id="rig-notes" hidden><summary>start-up notes (<span id="rig-notes-count">0</span>)</summary>
          <ul id="rig-notes-list"></ul></details>
        <p class="rig-small" id="rig-frames"></p>
      </div>
      <div>
        <h3 id="rig-stop-title">Latest stop of the drives</h3>
        <div id="rig-stop-report" aria-labelledby="rig-stop-title"></div>
      </div>
    </div>
    <div id="rig-plot"></div>
    <aside class="explain">
      <h3>Prediction against measurement</h3>
      <p>Run on rig sends the experiment above to the bridge; at the same time the browser simulates
      the same configuration (its simulated robot included), so the rig's robot (orange) and the
      browser's (pale teal) can be compared step by step. Jog moves the rig to a bend θ in the
      plane α at bounded rates (the bridge refuses targets beyond the rig's limits). The bridge checks every command against the
      rig's limits; the operator's page sends a heartbeat every ${HEARTBEAT_MS} ms, and the rig stops by
      itself when they stop (the page closed, frozen for a second or cut off). Anyone may e-stop; only the operator resets it.</p>
      <p>The bridge watches every device: a servo that falls silent, raises an alarm or leaves its
      state (or an IMU the estimator relies on that falls silent or reports an error) stops every
      drive and latches the e-stop. Each drive is sent a stop; one that
      does not confirm it in time is sent the next stronger one (quick stop, then disable, then a
      CAN NMT stop). The e-stop cannot be reset while a device is still failing.</p>
    </aside>`;
  $("rig-token").value = urlToken;
  $("rig-take").onclick = () => {
    const token = $("rig-token").value.trim();
    send("acquire_lease", token ? { token } : {});
  };
  $("rig-release").onclick = () => send("release_lease");
  $("rig-run").onclick = runOnRig;
  $("rig-stop").onclick = () => send("stop");
  $("rig-jog").onclick = () => {
    const theta = Number($("rig-jog-theta").value), alpha = Number($("rig-jog-alpha").value);
    // The bridge checks the target against the rig's limits and answers with the reason.
    if (!Number.isFinite(theta) || !Number.isFinite(alpha)) setError("Jog: θ and α must be numbers.");
    else send("jog", { theta, alpha });
  };
  $("rig-reset").onclick = () => send("reset_estop");
  $("rig-commission").onclick = () => send("commission");
  $("rig-estop").onclick = estop;
  buildBar();
  draw();
}

// The E-STOP bar: its button is the panel's E-STOP. The page keeps its end clear of the bar:
// --rig-bar-height (style.css) pads the body and the scroll-into-view margin.
function buildBar() {
  const bar = $("rig-bar");
  if (!bar) return;
  $("rig-bar-estop").onclick = estop;
  const pad = () => document.documentElement.style.setProperty("--rig-bar-height", `${bar.offsetHeight}px`);
  if (typeof ResizeObserver === "function") new ResizeObserver(pad).observe(bar);
  bar.pad = pad;
}

// ---- the connection ------------------------------------------------------------------------

function connect() {
  const url = withCode("/ws");
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  rig.connection = attempt ? "reconnecting" : "connecting";
  rig.reconnectInMs = null;
  draw();
  open = false;
  link.postMessage({ type: "connect", url: url.href });
}

function closed() {
  open = false;
  const wasOperator = rig.role === "operator";
  rig.role = "viewer";
  rig.clientId = null;
  pending.clear();
  if (rig.run?.status === "running") rig.run.status = "connection lost";
  if (rig.connection === "connected" && wasOperator) {
    setError("The connection to the bridge was lost: the bridge stopped the rig and released the lease.");
  }
  reconnectLater();
}

function reconnectLater() {
  const delay = BACKOFF_MS[Math.min(attempt, BACKOFF_MS.length - 1)];
  attempt++;
  rig.connection = "reconnecting";
  const until = performance.now() + delay;
  const tick = () => {
    rig.reconnectInMs = Math.max(0, until - performance.now());
    draw();
    if (rig.reconnectInMs <= 0) connect();
    else setTimeout(tick, Math.min(250, rig.reconnectInMs));
  };
  tick();
}

// Sends a command; returns its id (or null when not connected).
function send(type, fields = {}) {
  if (!open || rig.connection !== "connected") {
    setError(`Not connected to the bridge: ${type} was not sent.`);
    return null;
  }
  const id = nextId++;
  pending.set(id, { type, sentAt: performance.now() });
  link.postMessage({ type: "send", message: { type, id, ...fields } });
  return id;
}

// The page is alive: the link keeps sending heartbeats (operator) or pings (viewer). Called by
// a timer and on every message received (timers are throttled in a hidden tab, messages not).
let lastAlive = 0;
let aliveAsOperator = false;
function alive() {
  const now = performance.now();
  if (rig.role === "operator" && aliveAsOperator) rig.aliveGapMaxMs = Math.max(rig.aliveGapMaxMs ?? 0, now - lastAlive);
  lastAlive = now;
  aliveAsOperator = rig.role === "operator";
  link.postMessage({ type: "alive", operator: aliveAsOperator });
}

function estop() {
  const id = send("estop");
  if (id !== null) rig.estopSentAt = performance.now();
  else setError("Not connected to the bridge: the e-stop could not be sent. Use the rig's hardware stop.");
}

function receive(m) {
  switch (m.type) {
    case "hello":
      if (m.protocol_version !== PROTOCOL_VERSION) {
        setError(`The bridge speaks protocol ${m.protocol_version}; this page speaks ${PROTOCOL_VERSION}.`);
        link.postMessage({ type: "close" });
        link.onmessage = null;
        rig.connection = "none";
        break;
      }
      attempt = 0;
      rig.hello = m;
      rig.clientId = m.client_id;
      rig.role = m.role;
      rig.operator = m.operator;
      rig.estop = m.estop_latched;
      rig.estopReason = m.estop_reason ?? null;
      if (!rig.estop) rig.estopInfo = null;
      rig.notes = Array.isArray(m.notes) ? m.notes : [];
      rig.connection = "connected";
      rig.connectedOnce = true;
      alive();
      break;
    case "ack": {
      pending.delete(m.id);
      if (m.command === "acquire_lease") { rig.role = "operator"; rig.operator = rig.clientId; setError(""); }
      if (m.command === "release_lease") rig.role = "viewer";
      if (m.command === "start_experiment") startPrediction(m.run);
      if (m.command === "reset_estop") setError("");
      break;
    }
    case "error": {
      const sent = pending.get(m.id);
      pending.delete(m.id);
      const what = sent ? `${sent.type} refused` : "The bridge refused a message";
      // A reason that repeats its code ("rig: rig: …") reads once.
      const reason = String(m.reason ?? "").replace(new RegExp(`^${m.code}: `), "");
      const hint = ERROR_HINTS[m.code];
      setError(`${what} (${m.code}): ${reason}${hint ? `${/[.!?]$/.test(reason) ? "" : "."} ${hint}` : ""}`);
      break;
    }
    case "telemetry":
      telemetry(m);
      break;
    case "event":
      event(m);
      break;
    default:
      break; // a newer bridge's message: ignored, as the protocol asks
  }
  if (performance.now() - lastAlive > ALIVE_MS / 2 || aliveAsOperator !== (rig.role === "operator")) alive();
  queueDraw();
}

function event(m) {
  rig.log.push(m);
  if (rig.log.length > 50) rig.log.shift();
  switch (m.event) {
    case "lease":
      rig.operator = m.operator;
      rig.role = m.operator !== null && m.operator === rig.clientId ? "operator" : "viewer";
      if (m.reason === "taken_over" && m.operator !== rig.clientId) setError("Another client took control with the token.");
      if (m.reason === "heartbeat_timeout" && rig.role === "viewer" && rig.wasOperator) setError("The heartbeat ran out: the bridge stopped the rig and released the lease.");
      break;
    case "estop":
      rig.estop = true;
      rig.estopInfo = m;
      break;
    case "estop_reset":
      rig.estop = false;
      rig.estopInfo = null;
      rig.estopReason = null;
      break;
    case "stop_report":
      if (m.report) rig.stopReport = { report: m.report, current: true, atUnixS: m.at_unix_s ?? null };
      break;
    case "fault":
      setError(`Rig fault: ${m.reason}`);
      break;
    case "jog_done":
      rig.jogDone = m.target;
      break;
    case "commission":
      rig.commission = { progress: m.progress };
      break;
    case "commission_done":
      rig.commission = { done: m.result, saved: m.saved ?? null, previous: m.previous ?? null, notSaved: m.not_saved ?? null };
      break;
    case "commission_failed":
      rig.commission = { failed: { code: m.code, reason: m.reason } };
      setError(`Commissioning stopped (${m.code}): ${m.reason}. Every drive was disabled; reset the e-stop, then commission again.`);
      break;
    case "run_started":
      predictRun(m.run, m.config);
      break;
    case "run_finished":
      if (rig.run?.id === m.run) rig.run.status = m.status;
      break;
    default:
      break;
  }
  rig.wasOperator = rig.role === "operator";
}

function telemetry(t) {
  rig.telemetryCount++;
  const age = Date.now() - t.sent_at_ms;
  rig.ageMs = age >= 0 && age < 60_000 ? age : null;
  rig.mode = t.mode;
  rig.zeroKnown = typeof t.zero_known === "boolean" ? t.zero_known : null;
  rig.estop = t.estop_latched;
  if (!rig.estop) rig.estopInfo = null;
  rig.estopReason = t.estop_reason ?? null;
  if (Array.isArray(t.notes)) rig.notes = t.notes;
  rig.health = t.health ?? null;
  // The latest stop: the rig reports it until it is enabled again; after that the panel keeps
  // the last one it saw, marked as earlier.
  if (t.health?.stop) {
    const same = rig.stopReport?.current && rig.stopReport.report.started_at === t.health.stop.started_at;
    rig.stopReport = { report: t.health.stop, current: true, atUnixS: same ? rig.stopReport.atUnixS : null };
  } else if (rig.stopReport?.current) {
    rig.stopReport = { ...rig.stopReport, current: false };
  }
  rig.operator = t.operator;
  rig.role = t.operator !== null && t.operator === rig.clientId ? "operator" : "viewer";
  rig.wasOperator = rig.role === "operator";
  rig.clients = t.clients;
  rig.fault = t.fault;
  rig.state = t.truth ?? t.estimate;
  rig.tip = rig.state.slice(0, 3);
  rig.telemetry = t;
  if (t.run) {
    // A run under way when this page connected: plotted from here, predicted once its
    // configuration is fetched.
    if (rig.run?.id !== t.run.id) {
      newRun(t.run.id, t.loop.period_s, t.run.steps, null);
      fetchRunConfig(t.run.id);
    }
    const run = rig.run;
    run.k = t.run.k;
    if (t.run.k < run.steps) {
      run.measured[t.run.k] = t.tracking_error_cm;
      run.tips[t.run.k] = rig.tip;
    }
  }
}

// ---- runs and the prediction ----------------------------------------------------------------

function runOnRig() {
  const config = options.experiment();
  if (!config) { setError("The experiment above has problems (see the form): nothing was sent."); return; }
  setError("");
  rig.sentConfig = config;
  send("start_experiment", { config });
}

function newRun(id, period, steps, config) {
  rig.run = { id, period, steps, k: 0, measured: new Array(steps).fill(null), tips: [], predicted: null, config, status: "running" };
  plot?.destroy();
  plot = null;
  lastPlot = 0;
}

// The bridge accepted our run: simulate the configuration we sent.
function startPrediction(runId) {
  predictRun(runId, rig.sentConfig);
}

// Simulates run `runId`'s configuration in the browser, once per run, whoever started it: our
// own from what we sent, another client's from its `run_started` event or, for a run that was
// under way when this page connected, from `GET /runs/{id}.json`.
function predictRun(runId, config) {
  if (!config || predictor?.runId === runId) return;
  const steps = Math.floor(config.duration / config.period);
  if (rig.run?.id !== runId) newRun(runId, config.period, steps, config);
  else rig.run.config = config;
  predictor ??= makePredictor();
  predictor.postMessage({ type: "start", paused: false, runs: [{ controller: "prediction", json: JSON.stringify(config) }] });
  predictor.runId = runId;
}

// Fetches the configuration of run `id` (under way when this page connected) to predict it.
async function fetchRunConfig(id) {
  if (rig.fetchedRun === id) return;
  rig.fetchedRun = id;
  try {
    const response = await fetch(withCode(`/runs/${id}.json`), { cache: "no-store" });
    if (!response.ok) return; // an older bridge: the run stays measured-only
    const { config } = await response.json();
    if (rig.run?.id === id) predictRun(id, config);
  } catch {
    // the bridge went away: the reconnection says so
  }
}

function makePredictor() {
  const worker = experimentWorker();
  worker.onmessage = ({ data }) => {
    if (data.type === "result" && rig.run?.id === worker.runId) {
      const { columns } = data.runs[0];
      rig.run.predicted = { error: Array.from(columns.error), x: columns.x, y: columns.y, z: columns.z, theta: columns.theta, alpha: columns.alpha };
      queueDraw();
    } else if (data.type === "error") {
      setError(`The browser's prediction failed: ${data.message}`);
    }
  };
  return worker;
}

// ---- drawing -----------------------------------------------------------------------------

function setError(message) {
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

function queueDraw() {
  if (drawQueued) return;
  drawQueued = true;
  const wait = Math.max(0, DRAW_MS - (performance.now() - lastDraw));
  setTimeout(() => requestAnimationFrame(() => { drawQueued = false; draw(); }), wait);
}

const fmt = (v, digits = 1) => (Number.isFinite(v) ? v.toFixed(digits) : "—");

function draw() {
  lastDraw = performance.now();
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
  if (performance.now() - lastPlot >= PLOT_MS) drawPlot();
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

// Sets an element's text only when it changed (the panel redraws ten times a second).
function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

const seconds = (s) => (s < 1 ? `${Math.round(s * 1000)} ms` : `${fmt(s, 1)} s`);
const levelName = (level) => STOP_LEVELS[level] ?? String(level);

function element(tag, text, className) {
  const el = document.createElement(tag);
  if (text !== undefined) el.textContent = text;
  if (className) el.className = className;
  return el;
}

// What each list was last built from: a list is rebuilt only when that changes, its texts
// are updated in place.
const built = { devices: null, faults: null, notes: null, stop: null };

// The devices, the faults, the start-up notes, the frame counters and the latest stop.
function drawHealth() {
  const connected = rig.connection === "connected";
  const health = rig.health;
  const devices = Array.isArray(health?.devices) ? health.devices : [];
  const faults = Array.isArray(health?.faults) ? health.faults : [];
  const stop = rig.stopReport;
  $("rig-health").hidden = !(devices.length || stop || rig.notes.length);
  setText($("rig-devices-title"), connected ? "Devices" : "Devices (as last seen: not connected)");

  const list = $("rig-devices");
  const names = devices.map((d) => d.device).join("\n");
  if (names !== built.devices) {
    built.devices = names;
    list.replaceChildren(...devices.map((d) => {
      const li = element("li");
      li.dataset.device = d.device;
      li.append(element("span", "", "rig-dev-state"), " ", element("span", d.device, "rig-dev-name"), element("span", "", "rig-dev-detail"));
      return li;
    }));
  }
  devices.forEach((d, i) => {
    const li = list.children[i];
    const ok = d.ok !== false;
    if (li.dataset.ok !== String(ok)) {
      li.dataset.ok = String(ok);
      li.classList.toggle("fault", !ok);
    }
    setText(li.children[0], ok ? "ok" : "FAULT");
    const detail = [];
    if (!ok) detail.push(d.fault ?? "failed");
    if (d.silent_s === null || d.silent_s === undefined) detail.push("not heard yet");
    else if (d.silent_s > SILENT_SHOWN_S) detail.push(`silent for ${seconds(d.silent_s)}`);
    setText(li.children[2], detail.length ? ` — ${detail.join("; ")}` : "");
  });

  const faultsKey = JSON.stringify(faults);
  if (faultsKey !== built.faults) {
    built.faults = faultsKey;
    $("rig-faults").hidden = !faults.length;
    $("rig-faults-count").textContent = String(faults.length);
    $("rig-faults-list").replaceChildren(...faults.map((f) =>
      element("li", `${f.device} (${f.kind}) at rig time ${fmt(f.at, 2)} s: ${f.detail}`)));
  }

  const notesKey = rig.notes.join("\n");
  if (notesKey !== built.notes) {
    built.notes = notesKey;
    $("rig-notes").hidden = !rig.notes.length;
    $("rig-notes-count").textContent = String(rig.notes.length);
    $("rig-notes-list").replaceChildren(...rig.notes.map((n) => element("li", n)));
  }

  setText($("rig-frames"), health
    ? `frames on the rig's buses: ${health.foreign_frames ?? 0} foreign (no device's), ${health.malformed_frames ?? 0} malformed`
    : "");

  const stopKey = stop ? JSON.stringify(stop) : "";
  if (stopKey !== built.stop) {
    built.stop = stopKey;
    drawStopReport(stop);
  }
}

// How the latest stop of the drives went: what each was sent, and what it confirmed when.
function drawStopReport(stop) {
  const box = $("rig-stop-report");
  box.replaceChildren();
  if (!stop) {
    delete box.dataset.done;
    delete box.dataset.confirmed;
    delete box.dataset.cause;
    delete box.dataset.current;
    box.append(element("p", "none since the rig was enabled", "rig-line"));
    return;
  }
  const r = stop.report;
  const drives = Array.isArray(r.drives) ? r.drives : [];
  box.dataset.cause = r.cause;
  box.dataset.done = String(!!r.done);
  box.dataset.confirmed = String(!!r.confirmed);
  box.dataset.current = String(stop.current);
  const unconfirmed = drives.filter((d) => !d.confirmed).map((d) => d.device);
  const cause = { estop: "E-stop", fault: "Fault stop" }[r.cause] ?? `Stop (${r.cause})`;
  const when = stop.atUnixS ? ` at ${new Date(stop.atUnixS * 1000).toLocaleTimeString()}` : "";
  const outcome = r.confirmed ? "every drive confirmed"
    : `${unconfirmed.length} of ${drives.length} ${r.done ? "did not confirm" : "not confirmed yet"}: ${unconfirmed.join(", ")}`;
  box.append(element("p",
    `${cause}${when} (rig time ${fmt(r.started_at, 2)} s)${stop.current ? "" : ", before the rig was enabled again"}${r.done ? "" : ", in progress"}: ${outcome}.`,
    "rig-line"));
  const ul = element("ul", undefined, "rig-stop-drives");
  for (const d of drives) {
    const li = element("li");
    li.dataset.device = d.device;
    li.dataset.confirmed = String(!!d.confirmed);
    const sent = (d.sent ?? []).map(levelName).join(" → ") || "nothing sent";
    li.append(`${d.device}: ${sent}, `);
    if (d.confirmed) {
      li.append(`confirmed ${levelName(d.confirmed)}${Number.isFinite(d.confirmed_after_ms) ? ` after ${fmt(d.confirmed_after_ms, 1)} ms` : ""}`);
    } else {
      li.classList.add("unconfirmed");
      li.append(element("strong", r.done ? "not confirmed" : "not confirmed yet"));
    }
    ul.append(li);
  }
  box.append(ul);
  if (r.done && !r.confirmed) {
    box.append(element("p", "A drive that did not confirm its stop may still be powered: check it, and use the rig's hardware stop if it moves.", "rig-warning"));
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
  if (!robots) return;
  if (rig.state) robots.rig.pose(rig.state[3], rig.state[4]);
  const run = rig.run;
  const p = run?.predicted;
  if (p && run.status === "running" && p.theta.length) {
    const k = Math.min(run.k, p.theta.length - 1);
    robots.predicted.pose(p.theta[k], p.alpha[k]);
  } else if (!p || run.status !== "running") {
    robots.predicted.hide();
  }
}

// Measured against predicted tracking error over the run.
function drawPlot() {
  lastPlot = performance.now();
  const run = rig.run;
  if (!run) return;
  const holder = $("rig-plot");
  const x = Array.from({ length: run.steps }, (_, k) => k * run.period);
  const predicted = run.predicted ? x.map((_, k) => run.predicted.error[k] ?? null) : x.map(() => null);
  const data = [x, run.measured.slice(), predicted];
  run.points = { measured: run.measured.filter((v) => v !== null).length, predicted: predicted.filter((v) => v !== null).length };
  if (!plot) {
    holder.replaceChildren();
    plot = new uPlot({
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
    plot.setData(data);
  }
}
