// The experiment worker: loads the WebAssembly core and steps one experiment per controller in
// short time slices, so the page stays responsive. Messages in:
//   {type: "start", runs: [{controller, json}], paused}   new experiments (replacing any)
//   {type: "resume"} | {type: "pause"} | {type: "step", count} | {type: "reset"}
//   {type: "csv", controller, id}                          the log of one controller as CSV
// Messages out:
//   {type: "ready"} once loaded; {type: "progress", done, total, states}; {type: "result", runs}
//   when finished or paused; {type: "csv", id, text}; {type: "error", message}.
import init, { JsExperiment } from "../pkg/cdcr_wasm.js";

// Log columns sent to the page for the plots and the replay.
const COLUMNS = ["time", "error", "x", "y", "z", "theta", "alpha", "ref_theta", "ref_alpha",
  "dl1", "dl2", "dl3", "dl4", "solver_time_us"];
const SLICE_MS = 25; // work per slice before yielding to the message queue

let runs = []; // [{controller, experiment}]
let running = false;
let generation = 0; // bumps on every start/reset so stale slices stop

const ready = init().then(() => postMessage({ type: "ready" }));

// Yields to the event loop without the 4 ms clamp of nested timers.
const channel = new MessageChannel();
let wake = null;
channel.port1.onmessage = () => wake?.();
const yieldNow = () => new Promise((resolve) => { wake = resolve; channel.port2.postMessage(0); });

function totals() {
  let done = 0, total = 0;
  for (const r of runs) { done += r.experiment.stepsDone; total += r.experiment.stepsTotal; }
  return { done, total };
}

function postProgress() {
  postMessage({ type: "progress", ...totals(), states: runs.map((r) => Array.from(r.experiment.state())) });
}

// Everything the page needs to draw a finished (or paused) run.
function postResult() {
  const out = runs.map(({ controller, experiment }) => {
    const columns = {};
    for (const name of COLUMNS) columns[name] = experiment.column(name);
    return {
      controller,
      metrics: JSON.parse(experiment.metrics()),
      digest: experiment.digest(),
      finished: experiment.finished,
      reference: experiment.referencePath(),
      columns,
    };
  });
  postMessage({ type: "result", ...totals(), runs: out });
}

// Steps every unfinished experiment, one step each in turn, until all are done or paused.
async function loop(gen) {
  while (running && gen === generation) {
    const started = performance.now();
    let busy = false;
    do {
      busy = false;
      for (const r of runs) {
        if (!r.experiment.finished) { r.experiment.step(1); busy = true; }
      }
    } while (busy && performance.now() - started < SLICE_MS);
    postProgress();
    if (!busy) { running = false; postResult(); return; }
    await yieldNow();
  }
}

function freeAll() {
  for (const r of runs) r.experiment.free();
  runs = [];
}

onmessage = async ({ data }) => {
  await ready;
  try {
    switch (data.type) {
      case "start": {
        generation++;
        freeAll();
        runs = data.runs.map(({ controller, json }) => ({ controller, experiment: new JsExperiment(json) }));
        running = !data.paused;
        postProgress();
        if (running) loop(generation);
        break;
      }
      case "resume":
        if (!running && runs.length) { running = true; loop(generation); }
        break;
      case "pause":
        if (running) { running = false; generation++; postResult(); }
        break;
      case "step":
        running = false;
        generation++;
        for (const r of runs) r.experiment.step(data.count ?? 1);
        postProgress();
        postResult();
        break;
      case "reset":
        running = false;
        generation++;
        freeAll();
        break;
      case "csv": {
        const r = runs.find((x) => x.controller === data.controller);
        postMessage({ type: "csv", id: data.id, text: r ? r.experiment.toCsv(false) : "" });
        break;
      }
    }
  } catch (e) {
    running = false;
    postMessage({ type: "error", message: String(e?.message ?? e) });
  }
};
