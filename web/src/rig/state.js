// What the Rig panel knows, in two objects that its modules import (nothing else of the panel
// is mutable at module level): `rig`, what the bridge has said and the panel shows (also
// window.cdcrRig, for the tests), and `panel`, the panel's own workings (the link, the
// commands in flight, the prediction's worker, the 3D robots, the plot, the redraw's timing).
// And the panel's fixed numbers.

export const PROTOCOL_VERSION = 1;
export const RIG_COLOR = "#ff7f0e"; // the rig, measured (none of the controllers' colours)
export const PREDICTED_COLOR = "#17becf"; // the browser's simulation of the same experiment
export const HEARTBEAT_MS = 100; // while operator (rig-link.js): well under the bridge's 300 ms timeout
export const ALIVE_MS = 100; // the page tells the link it is alive this often
export const BACKOFF_MS = [500, 1000, 2000, 4000, 8000];
export const DRAW_MS = 100; // redraw the robots and the texts at most this often
export const PLOT_MS = 250; // and the plot
export const SILENT_SHOWN_S = 0.05; // a device's silence is shown from this age on
export const STOP_LEVELS = { quick_stop: "quick stop", disable: "disable", nmt_stop: "NMT stop" };
// What to do about a refusal, beside the bridge's reason.
export const ERROR_HINTS = {
  zero_unknown: "Commission the rig first (Commission, below Jog): it tensions the cables and finds the straight pose.",
  too_slow: "The rig did not move: the bridge timed this controller on its own computer first. In the form above, a longer sampling period T, fewer particles N or iterations, or shorter horizons make its step fit.",
};

export const rig = {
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

export const panel = {
  // The connection (connection.js).
  link: null, // the worker holding the WebSocket (rig-link.js)
  open: false, // the socket is open
  attempt: 0, // failed connection attempts since the last hello
  nextId: 1,
  pending: new Map(), // id → {type, sentAt}
  lastAlive: 0, // when the link was last told the page is alive (performance.now())
  aliveAsOperator: false, // and whether as the operator
  // What initRig was given (index.js): {view, experiment}.
  options: null,
  // The prediction (prediction.js).
  predictor: null, // the worker simulating the rig's experiment in the browser
  // The drawing (render.js, health.js).
  robots: null, // {rig, predicted}
  plot: null,
  drawQueued: false,
  lastDraw: 0,
  lastPlot: 0,
  // What each list of health.js was last built from: a list is rebuilt only when that
  // changes, its texts are updated in place.
  built: { devices: null, faults: null, notes: null, stop: null },
};
