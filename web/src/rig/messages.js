// What the bridge sends the Rig panel (docs/protocol.md): the hello, the answers to its
// commands (ack, error), telemetry and events, each into the panel's state (state.js) and a
// redraw.
import { rig, panel, PROTOCOL_VERSION, ALIVE_MS, ERROR_HINTS } from "./state.js";
import { alive } from "./connection.js";
import { newRun, startPrediction, predictRun, fetchRunConfig } from "./prediction.js";
import { queueDraw, setError } from "./render.js";

export function receive(m) {
  switch (m.type) {
    case "hello":
      if (m.protocol_version !== PROTOCOL_VERSION) {
        setError(`The bridge speaks protocol ${m.protocol_version}; this page speaks ${PROTOCOL_VERSION}.`);
        panel.link.postMessage({ type: "close" });
        panel.link.onmessage = null;
        rig.connection = "none";
        break;
      }
      panel.attempt = 0;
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
      panel.pending.delete(m.id);
      if (m.command === "acquire_lease") { rig.role = "operator"; rig.operator = rig.clientId; setError(""); }
      if (m.command === "release_lease") rig.role = "viewer";
      if (m.command === "start_experiment") startPrediction(m.run);
      if (m.command === "reset_estop") setError("");
      break;
    }
    case "error": {
      const sent = panel.pending.get(m.id);
      panel.pending.delete(m.id);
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
  if (performance.now() - panel.lastAlive > ALIVE_MS / 2 || panel.aliveAsOperator !== (rig.role === "operator")) alive();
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
