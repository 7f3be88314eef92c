// The browser's prediction of a run on the rig: the run's configuration simulated in an
// experiment worker of the page's own (boot.js), whoever started the run, so that the rig's
// measured robot and error can be drawn against the predicted ones (render.js).
import { rig, panel } from "./state.js";
import { withCode } from "./address.js";
import { queueDraw, setError } from "./render.js";
import { experimentWorker } from "../boot.js";

export function newRun(id, period, steps, config) {
  rig.run = { id, period, steps, k: 0, measured: new Array(steps).fill(null), tips: [], predicted: null, config, status: "running" };
  panel.plot?.destroy();
  panel.plot = null;
  panel.lastPlot = 0;
}

// The bridge accepted our run: simulate the configuration we sent.
export function startPrediction(runId) {
  predictRun(runId, rig.sentConfig);
}

// Simulates run `runId`'s configuration in the browser, once per run, whoever started it: our
// own from what we sent, another client's from its `run_started` event or, for a run that was
// under way when this page connected, from `GET /runs/{id}.json`.
export function predictRun(runId, config) {
  if (!config || panel.predictor?.runId === runId) return;
  const steps = Math.floor(config.duration / config.period);
  if (rig.run?.id !== runId) newRun(runId, config.period, steps, config);
  else rig.run.config = config;
  panel.predictor ??= makePredictor();
  panel.predictor.postMessage({ type: "start", paused: false, runs: [{ controller: "prediction", json: JSON.stringify(config) }] });
  panel.predictor.runId = runId;
}

// Fetches the configuration of run `id` (under way when this page connected) to predict it.
export async function fetchRunConfig(id) {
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
