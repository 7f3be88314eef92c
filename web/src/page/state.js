// What the teaching page knows, in two objects that its modules import (nothing else of the
// page is mutable at module level): `page`, the experiment and its results (also window.cdcr,
// for the tests), and `ui`, the page's own workings (the order the controllers were ticked in,
// the replay, explore mode's pending edit, the CSV exports awaited); and what every part of the
// page uses: the controllers' colours, the page's state (body[data-state], which buttons are
// enabled) and the alert.

export const COLORS = { "qpso-mpc": "#1f77b4", "pso-mpc": "#d62728", mpc: "#2ca02c", "qpso-nmpc": "#9467bd", recorded: "#ff7f0e" };

// Page state, also exposed as window.cdcr for the tests.
export const page = {
  state: "loading", // loading | idle | running | paused | done | error
  runs: [], // results from the worker: [{controller, metrics, columns, reference, …}]
  controllers: [], // controllers of the current experiment, in order
  configs: [], // their configuration objects
  shared: null, // a configuration restored from the URL, used as-is until the form changes
  base: null, // that configuration, kept after edits: what the form does not show stays exact
  basePlant: null, // the plant preset the form showed for it
  runId: 0, // the experiment the worker's messages must belong to (stale ones are dropped)
  timerResolutionUs: null, // the clock's resolution, µs (solver times are rounded to it)
  clicks: [], // performance.now() of handled clicks (responsiveness test)
  lesson: null, // the lesson open: {id, variant}
  recorded: null, // a recorded run replayed: {run, label, text}; page.runs[0] while it is
  view: null, // the RobotView, the SwarmView and the Plots (for the tests and for profiling)
  swarm: null,
  plots: null,
  exploring: false, // the run in flight was started by an edit in explore mode
  explored: [], // explore mode: {edit, drawn} (performance.now()) of each edit's redraw (measure.mjs)
  problem: null, // the core's last refusal of the form's configuration: {path, value, reason, message}
  sharedOrder: null, // the controllers of a restored link, in its order (share.js, main.js)
  editAt: null, // explore mode: performance.now() of the edit whose re-run is in flight (runs.js)
  readyAt: null, // performance.now() when the page became interactive (measure.mjs)
};
window.cdcr = page;

export const ui = {
  // Ticked controllers in the order they were ticked; the first is drawn solid, the others as
  // ghosts (form.js).
  tickOrder: [],
  replay: null, // {start, from} while playing (replay.js)
  exploreTimer: null, // explore mode: the re-run of the edit being handled (runs.js)
  csvId: 0, // the last CSV asked of the worker (export.js)
  csvWaiters: new Map(), // id → resolve, for the worker's "csv" answer
};

export const $ = (id) => document.getElementById(id);

export function setState(state) {
  page.state = state;
  document.body.dataset.state = state;
  $("run").disabled = state === "running" || state === "loading";
  $("pause").disabled = state !== "running";
  $("export-csv").disabled = !page.runs.length;
  $("export-png").disabled = !page.runs.length;
  $("replay").disabled = !page.runs.length;
}

export function showAlert(message) {
  const alert = $("alert");
  alert.textContent = message;
  alert.hidden = !message;
}
