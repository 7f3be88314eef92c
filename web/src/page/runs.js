// The experiment's runs in the worker: starting the form's (Run, Step, explore mode's edits),
// resetting, and what the worker answers: progress, results, the swarm, CSV, failures.
import { SWARMS } from "../config.js";
import { worker } from "../boot.js";
import { page, ui, COLORS, $, setState, showAlert } from "./state.js";
import { selectedControllers, showRunProblems } from "./form.js";
import { experimentConfigs } from "./experiment.js";
import { showResults } from "./results.js";
import { stopReplay } from "./replay.js";
import { csvReceived } from "./export.js";

// What the experiment worker (boot.js: a pool of them) answers; main.js listens with it.
export function onWorkerMessage({ data }) {
  // Progress, results and failures of an experiment since replaced or reset are dropped.
  if (["progress", "result", "error"].includes(data.type) && data.run !== page.runId) return;
  switch (data.type) {
    case "progress":
      $("progress").max = data.total || 1;
      $("progress").value = data.done;
      $("status").textContent = `${page.recorded ? "predicting: " : ""}${data.done} / ${data.total} steps`;
      if (!page.recorded) page.view.showStates(data.states);
      break;
    case "result":
      // A recorded run goes first, its prediction after it.
      page.runs = page.recorded ? [page.recorded.run, ...data.runs] : data.runs;
      showResults();
      if (page.exploring && page.editAt !== null) {
        page.explored.push({ edit: page.editAt, drawn: performance.now() });
        page.editAt = null;
      }
      setState(data.runs.every((r) => r.finished) ? "done" : "paused");
      $("status").textContent = page.state === "done" ? `done: ${data.total} steps` : `paused at ${data.done} / ${data.total}`;
      break;
    case "swarm":
      page.swarm.show(data);
      break;
    case "csv":
      csvReceived(data);
      break;
    case "error":
      showAlert(`The run failed: ${data.message}`);
      setState("error");
      break;
  }
}

// Starts the form's experiment in the worker (paused: only prepare it, for the step button).
// An edit in explore mode (`explore`: the edit's performance.now()) supersedes the run in
// flight and keeps the last results on screen until the new ones replace them.
export function start(paused = false, explore = null) {
  const experiment = experimentConfigs();
  if (!experiment) return false;
  showAlert("");
  showRunProblems([]);
  stopReplay();
  page.recorded = null;
  page.exploring = explore !== null;
  page.editAt = explore;
  page.controllers = experiment.controllers;
  page.configs = experiment.configs;
  if (!page.exploring) page.runs = [];
  const colors = page.controllers.map((c) => COLORS[c]);
  page.view.setRobots(colors);
  if (!page.exploring) {
    page.view.setTraces([], colors);
    page.plots.clear();
    $("metrics").tBodies[0].replaceChildren();
  }
  page.swarm.setControllers(page.controllers.filter((c) => SWARMS.includes(c)), COLORS, experiment.configs[0].period);
  $("legend").innerHTML = page.controllers.map((c, i) => `<span><i style="background:${COLORS[c]}"></i>${c}${i ? " (ghost)" : ""}</span>`).join("");
  page.runId++;
  worker.postMessage({
    type: "start",
    run: page.runId,
    paused,
    runs: experiment.controllers.map((controller, i) => ({ controller, json: JSON.stringify(experiment.configs[i]) })),
  });
  setState(paused ? "paused" : "running");
  page.swarm.follow(null); // the swarm of the experiment's next step (after "start" reaches the worker)
  return true;
}

// Explore mode: an edit re-runs the experiment once the edit's events are all handled (a
// plant change loads its preset on "change", after "input"); edits within one task are one run.
export function exploreSoon() {
  if (!$("explore").checked || page.state === "loading") return;
  const edit = performance.now();
  clearTimeout(ui.exploreTimer);
  ui.exploreTimer = setTimeout(() => {
    ui.exploreTimer = null;
    start(false, edit);
  }, 0);
}

// Stops and forgets the experiment in flight (its late messages are dropped: a new run id).
export function resetRun(status) {
  page.runId++;
  worker.postMessage({ type: "reset" });
  stopReplay();
  page.runs = [];
  page.configs = [];
  page.plots.clear();
  page.swarm.reset();
  $("metrics").tBodies[0].replaceChildren();
  page.view.setRobots(selectedControllers().map((c) => COLORS[c]));
  $("progress").max = 1;
  $("progress").value = 0;
  $("status").textContent = status;
  setState("idle");
}

// Run, Pause, Step and Reset; a new task or plant; explore mode's edits; the clicks handled,
// for the responsiveness test (page.clicks).
export function wireRuns() {
  document.addEventListener("click", () => page.clicks.push(performance.now()), true);
  $("run").onclick = () => {
    if (page.state === "paused" && page.runs.length && page.runs.some((r) => !r.finished)) {
      worker.postMessage({ type: "resume" });
      setState("running");
    } else start(false);
  };
  $("pause").onclick = () => worker.postMessage({ type: "pause" });
  // Step during a run pauses it and takes one more step (the run is kept); otherwise it steps
  // the paused experiment, or prepares the form's and takes its first step.
  $("step").onclick = () => {
    if (page.state === "running") worker.postMessage({ type: "pause" });
    else if (page.state !== "paused" && !start(true)) return;
    worker.postMessage({ type: "step", count: 1 });
  };
  $("reset").onclick = () => resetRun("reset");
  // A new task or plant stops the experiment in flight: it would finish under the new form.
  for (const id of ["task", "plant"]) {
    $(id).addEventListener("change", () => {
      if (page.state === "running" || page.state === "paused") resetRun(`the ${id} changed, so the run was stopped: press Run for the new one`);
    });
  }
  // Registered after the form's own listeners: the edit is in the form when it runs.
  $("form").addEventListener("input", exploreSoon);
  $("explore").addEventListener("change", () => { if ($("explore").checked) exploreSoon(); });
}
