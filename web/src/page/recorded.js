// Recorded runs in the replay (the page's side of ../recorded.js): a CSV log chosen or dropped
// on the view, or a rig run from the bridge's run log replayed beside the browser's prediction
// of its configuration.
import { SWARMS } from "../config.js";
import { worker } from "../boot.js";
import { withCode } from "../rig/index.js";
import { parseLog, periodOf, listRuns, fetchRun } from "../recorded.js";
import { page, COLORS, $, setState, showAlert } from "./state.js";
import { describe } from "./form.js";
import { resetRun } from "./runs.js";
import { showResults } from "./results.js";

// Replays a recorded log (`parseLog`'s) in the 3D view, the plots and the table, beside the
// prediction of its configuration when it has one (a rig run's, from the bridge): the worker
// simulates that configuration, and the recorded run is drawn first (solid), the prediction
// as its ghost.
export function openRecorded({ log, config, label, text }) {
  resetRun(`opened ${label}`);
  showAlert("");
  page.recorded = {
    run: { controller: "recorded", label, metrics: log.metrics, columns: log.columns, reference: log.reference, finished: true, digest: null },
    label,
    text,
  };
  if (!config) {
    page.controllers = [];
    page.configs = [{ period: periodOf(log.columns), task: { kind: "recorded" } }];
    page.runs = [page.recorded.run];
    page.view.setRobots([COLORS.recorded]);
    legend([["recorded", label]]);
    showResults();
    setState("done");
    $("status").textContent = `${label}: ${log.columns.time.length} samples (no configuration to predict it from)`;
    return;
  }
  const json = JSON.stringify(config);
  const controller = describe(config).controller;
  page.controllers = [controller];
  page.configs = [config];
  page.view.setRobots([COLORS.recorded, COLORS[controller]]);
  legend([["recorded", label], [controller, `predicted: ${controller} (ghost)`]]);
  page.swarm.setControllers(SWARMS.includes(controller) ? [controller] : [], COLORS, config.period);
  page.runId++;
  worker.postMessage({ type: "start", run: page.runId, paused: false, runs: [{ controller, json }] });
  setState("running");
}

// The legend under the view: [colour key, text] per robot (the text as text, never HTML).
function legend(items) {
  $("legend").replaceChildren(...items.map(([key, text]) => {
    const span = document.createElement("span");
    const swatch = document.createElement("i");
    swatch.style.background = COLORS[key];
    span.append(swatch, text);
    return span;
  }));
}

// Reads a dropped or chosen CSV file and replays it.
export async function openFile(file) {
  try {
    const text = await file.text();
    openRecorded({ log: parseLog(text), config: null, label: `recorded: ${file.name}`, text });
  } catch (e) {
    showAlert(`${file.name} could not be replayed: ${e.message ?? e}`);
  }
}

// The bridge's recorded runs in the chooser (hidden when the page is not served by a bridge);
// returns whether the page is served by one.
export async function refreshRecorded() {
  const runs = await listRuns((path) => withCode(path));
  const bridge = runs !== null;
  $("recorded-runs-label").hidden = !bridge;
  $("open-recorded").hidden = !bridge;
  if (!bridge) return false;
  $("open-recorded").disabled = !runs.length;
  const chosen = $("recorded-runs").value;
  $("recorded-runs").replaceChildren(...(runs.length
    ? runs.map((r) => new Option(`${r.id}: ${r.task}, ${r.controller}, ${r.status}, ${r.samples} samples`, String(r.id), false, String(r.id) === chosen))
    : [new Option("no recorded runs yet", "", true, true)]));
  return true;
}

export async function openBridgeRun() {
  const id = Number($("recorded-runs").value);
  if (!Number.isInteger(id)) return;
  try {
    const { detail, log, text } = await fetchRun((path) => withCode(path), id);
    openRecorded({ log, config: detail.config, label: `rig run ${id} (${detail.status})`, text });
  } catch (e) {
    showAlert(`Rig run ${id} could not be replayed: ${e.message ?? e}`);
  }
}

// A CSV log chosen or dropped on the view, and the bridge's recorded runs in the chooser.
export function wireRecorded() {
  $("recorded-file").onchange = () => { const f = $("recorded-file").files[0]; if (f) openFile(f); $("recorded-file").value = ""; };
  $("open-recorded").onclick = openBridgeRun;
  $("recorded-runs").addEventListener("focus", refreshRecorded);
  const wrap = $("view").parentElement;
  wrap.addEventListener("dragover", (e) => { e.preventDefault(); wrap.classList.add("dropping"); });
  wrap.addEventListener("dragleave", () => wrap.classList.remove("dropping"));
  wrap.addEventListener("drop", (e) => {
    e.preventDefault();
    wrap.classList.remove("dropping");
    const f = e.dataTransfer?.files?.[0];
    if (f) openFile(f);
  });
}
