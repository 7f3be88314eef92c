// The experiment worker: loads the WebAssembly core and steps one experiment per controller in
// short time slices, so the page stays responsive. Messages in:
//   {type: "module", module}   first: the core compiled by the page (boot.js), or null to load it
//   {type: "start", run, runs: [{controller, json}], paused}   new experiments (replacing any);
//                                                          `run` tags their progress, results
//                                                          and errors, so the page drops stale ones
//   {type: "resume"} | {type: "pause"} | {type: "step", count} | {type: "reset"}
//   {type: "csv", controller, id}                          the log of one controller as CSV
//   {type: "swarm", controller, step, id}                  the swarm of one controller's step
//                                                          (step null: the next one it runs)
// Messages out:
//   {type: "ready", timerResolutionUs} once loaded (the resolution of the clock that times the
//   solver, µs); {type: "progress", done, total, states}; {type: "result", runs}
//   when finished or paused; {type: "csv", id, text}; {type: "swarm", id, controller, step, trace}
//   (trace: the step's generations as typed arrays, or null past the end); {type: "error", message}.
import init, { JsExperiment } from "../pkg/cdcr_wasm.js";

// Log columns sent to the page for the plots and the replay.
const COLUMNS = ["time", "error", "x", "y", "z", "theta", "alpha", "ref_theta", "ref_alpha",
  "dl1", "dl2", "dl3", "dl4", "cost", "solver_time_us"];
const SLICE_MS = 25; // work per slice before yielding to the message queue

let runs = []; // [{controller, json, experiment}]
let running = false;
let runId = 0; // the page's id of the experiment, echoed in progress, result and error
let generation = 0; // bumps on every start/reset so stale slices stop
// Swarm traces: a copy of a run replays its steps up to the one asked for and records that one
// (the same seed gives the same steps); or the running experiment records its next step.
const tracers = new Map(); // controller → JsExperiment
let liveSwarm = null; // {controller, id}: the request for a running experiment's next step

// The core: the page's compiled module (boot.js) when it sends one, else fetched here.
let given;
const module = new Promise((resolve) => { given = resolve; });
const ready = module
  .then((m) => init(m ? { module_or_path: m } : undefined))
  .then(() => postMessage({ type: "ready", timerResolutionUs: timerResolution() }));

// The resolution of this worker's clock, µs, which times the solver (its times are rounded to
// it): the least step of performance.now() seen over 3 ms, to the nearest of the usual
// resolutions (5 µs cross-origin isolated, 100 µs otherwise). Measured here, off the page's
// main thread, while the page starts.
function timerResolution() {
  let least = Infinity, last = performance.now();
  const until = last + 3;
  while (last < until) {
    const now = performance.now();
    if (now > last) { least = Math.min(least, now - last); last = now; }
  }
  const us = least * 1000;
  return [1, 5, 10, 20, 50, 100, 1000].find((r) => r >= us * 0.9) ?? 1000;
}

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
  postMessage({ type: "progress", run: runId, ...totals(), states: runs.map((r) => Array.from(r.experiment.state())) });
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
  postMessage({ type: "result", run: runId, ...totals(), runs: out });
}

// A JsSwarmTrace as plain typed arrays (freed here), and the buffers to transfer.
function plainTrace(js) {
  const trace = {
    dim: js.dim, particles: js.particles, generations: js.generations,
    lower: js.lower(), upper: js.upper(), positions: js.positions(), leader: js.leader(),
    leaderCost: js.leaderCost(), meanBest: js.meanBest(), eta: js.eta(),
  };
  js.free();
  return trace;
}

function postSwarm(id, controller, step, js) {
  const trace = js ? plainTrace(js) : null;
  const buffers = trace ? Object.values(trace).filter((v) => ArrayBuffer.isView(v)).map((v) => v.buffer) : [];
  postMessage({ type: "swarm", id, controller, step, trace }, buffers);
}

// The swarm of `controller`'s step `step`, from its tracer (rebuilt when asked for an earlier step).
function swarmAt(controller, step) {
  const run = runs.find((r) => r.controller === controller);
  if (!run) return null;
  let tracer = tracers.get(controller);
  if (!tracer || tracer.stepsDone > step) {
    tracer?.free();
    tracer = new JsExperiment(run.json);
    tracers.set(controller, tracer);
  }
  tracer.step(step - tracer.stepsDone);
  return tracer.finished ? null : tracer.stepTraced();
}

// Answers a request for the next running step when the runs stop first: with the last step taken.
function answerLive() {
  if (!liveSwarm) return;
  const { controller, id } = liveSwarm;
  liveSwarm = null;
  const run = runs.find((r) => r.controller === controller);
  const step = Math.max(0, (run?.experiment.stepsDone ?? 1) - 1);
  postSwarm(id, controller, step, swarmAt(controller, step));
}

// Steps every unfinished experiment, one step each in turn, until all are done or paused.
async function loop(gen) {
  while (running && gen === generation) {
    const started = performance.now();
    let busy = false;
    do {
      busy = false;
      for (const r of runs) {
        if (r.experiment.finished) continue;
        busy = true;
        if (liveSwarm?.controller === r.controller) {
          const { id } = liveSwarm;
          liveSwarm = null;
          postSwarm(id, r.controller, r.experiment.stepsDone, r.experiment.stepTraced());
        } else r.experiment.step(1);
      }
    } while (busy && performance.now() - started < SLICE_MS);
    postProgress();
    if (!busy) { running = false; postResult(); answerLive(); return; }
    await yieldNow();
  }
}

function freeAll() {
  for (const r of runs) r.experiment.free();
  runs = [];
  for (const t of tracers.values()) t.free();
  tracers.clear();
  liveSwarm = null;
}

onmessage = async ({ data }) => {
  if (data.type === "module") {
    given(data.module);
    return;
  }
  await ready;
  try {
    switch (data.type) {
      case "start": {
        generation++;
        freeAll();
        runId = data.run ?? 0;
        runs = data.runs.map(({ controller, json }) => ({ controller, json, experiment: new JsExperiment(json) }));
        running = !data.paused;
        postProgress();
        if (running) loop(generation);
        break;
      }
      case "resume":
        if (!running && runs.length) { running = true; loop(generation); }
        break;
      case "pause":
        if (running) { running = false; generation++; postResult(); answerLive(); }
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
      case "swarm": {
        const run = runs.find((r) => r.controller === data.controller);
        if (data.step === null && running && run && !run.experiment.finished) {
          liveSwarm = { controller: data.controller, id: data.id };
        } else {
          const step = data.step ?? Math.max(0, (run?.experiment.stepsDone ?? 1) - 1);
          postSwarm(data.id, data.controller, step, swarmAt(data.controller, step));
        }
        break;
      }
      case "csv": {
        const r = runs.find((x) => x.controller === data.controller);
        postMessage({ type: "csv", id: data.id, text: r ? r.experiment.toCsv(false) : "" });
        break;
      }
    }
  } catch (e) {
    running = false;
    postMessage({ type: "error", run: runId, message: String(e?.message ?? e) });
  }
};
