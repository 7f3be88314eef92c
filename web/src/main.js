// The teaching page: the form, the worker that runs the experiments, the 3D replay, the plots,
// the metrics table and sharing by URL.
import init, { configToQuery, queryToConfig, paperConfig } from "../pkg/cdcr_wasm.js";
import { TASKS, CONTROLLERS, PLANTS, PARAMS, EXTRA, buildConfig, applyParams, paramsOf, extrasOf, checkParam, checkWork } from "./config.js";
import { RobotView } from "./scene.js";
import { Plots } from "./plots.js";
import { initRig } from "./rig.js";
import { SwarmView } from "./swarm.js";

const $ = (id) => document.getElementById(id);
const COLORS = { "qpso-mpc": "#1f77b4", "pso-mpc": "#d62728", mpc: "#2ca02c", "qpso-nmpc": "#9467bd" };
const SWARMS = ["qpso-mpc", "pso-mpc", "qpso-nmpc"]; // the controllers that optimise with a swarm
const METRICS = ["mean_error_cm", "std_error_cm", "max_error_cm", "response_time_s", "solver_time_median_us"];

// Page state, also exposed as window.cdcr for the tests.
const page = {
  state: "loading", // loading | idle | running | paused | done | error
  runs: [], // results from the worker: [{controller, metrics, columns, reference, …}]
  controllers: [], // controllers of the current experiment, in order
  configs: [], // their configuration objects
  shared: null, // a configuration restored from the URL, used as-is until the form changes
  clicks: [], // performance.now() of handled clicks (responsiveness test)
  view: null, // the RobotView and the SwarmView (for the tests and for profiling)
  swarm: null,
};
window.cdcr = page;

function setState(state) {
  page.state = state;
  document.body.dataset.state = state;
  $("run").disabled = state === "running" || state === "loading";
  $("pause").disabled = state !== "running";
  $("export-csv").disabled = !page.runs.length;
  $("export-png").disabled = !page.runs.length;
  $("replay").disabled = !page.runs.length;
}

function showAlert(message) {
  const alert = $("alert");
  alert.textContent = message;
  alert.hidden = !message;
}

// ---- the form ----------------------------------------------------------------------------

function buildForm() {
  $("task").append(...TASKS.map((t) => new Option(t, t, t === "circle", t === "circle")));
  $("plant").append(...PLANTS.map((p) => new Option(p, p, p === "ideal", p === "ideal")));
  for (const c of CONTROLLERS) {
    const label = document.createElement("label");
    label.className = "check";
    label.innerHTML = `<input type="checkbox" name="controller" value="${c}"${c === "qpso-mpc" ? " checked" : ""}>
      <span class="swatch" style="background:${COLORS[c]}"></span>${c}`;
    $("controllers").append(label);
  }
  const defaults = paramsOf(JSON.parse(paperConfig("circle", "qpso-mpc", "ideal", 0n)));
  for (const spec of PARAMS) {
    const label = document.createElement("label");
    label.innerHTML = `${spec.label}
      <input id="${spec.id}" type="number" step="${spec.int ? 1 : "any"}" min="${spec.min}" max="${spec.max}" value="${defaults[spec.id]}">
      <span class="field-error" id="err-${spec.id}"></span>`;
    $("params").append(label);
  }
  for (const spec of EXTRA) {
    const label = document.createElement("label");
    label.innerHTML = `${spec.label}
      <input id="${spec.id}" type="number" step="any" min="${spec.min}" max="${spec.max}"${spec.blank ? ` placeholder="${spec.placeholder ?? "unlimited"}"` : ""}>
      <span class="field-error" id="err-${spec.id}"></span>`;
    $(`params-${spec.group}`).append(label);
    setField(spec.id, defaults[spec.id]);
  }
  // Editing the form drops a restored shared configuration; a task change resets T to its default.
  $("form").addEventListener("input", () => { page.shared = null; });
  // A plant change loads that preset's robot settings.
  $("plant").addEventListener("change", () => {
    const preset = extrasOf(JSON.parse(paperConfig($("task").value, "mpc", $("plant").value, 0n)));
    for (const spec of EXTRA) if (spec.group === "plant" && !spec.keep) setField(spec.id, preset[spec.id]);
  });
  $("task").addEventListener("change", () => {
    $("period").value = JSON.parse(paperConfig($("task").value, "mpc", "ideal", 0n)).period;
  });
}

function setField(id, value) {
  if (value !== undefined) $(id).value = value === null ? "" : String(value);
}

// Ticked controllers in the order they were ticked; the first is drawn solid, the others as ghosts.
const tickOrder = [];
function selectedControllers() {
  const ticked = [...document.querySelectorAll("input[name=controller]:checked")].map((c) => c.value);
  return [...tickOrder.filter((c) => ticked.includes(c)), ...ticked.filter((c) => !tickOrder.includes(c))];
}

// Reads and checks the form; returns {task, plant, seed, params, controllers} or null, with a
// message beside each bad field.
function readForm() {
  let ok = true;
  const fail = (id, message) => { $(`err-${id}`).textContent = message; if (message) ok = false; };
  const seed = Number($("seed").value);
  fail("seed", Number.isInteger(seed) && seed >= 0 && seed <= 2 ** 53 - 1 ? "" : "a whole number from 0 to 2⁵³−1");
  const params = {};
  for (const spec of PARAMS) {
    params[spec.id] = Number($(spec.id).value);
    fail(spec.id, $(spec.id).value === "" ? "enter a number" : checkParam(spec, params[spec.id]));
  }
  for (const spec of EXTRA) {
    const text = $(spec.id).value.trim();
    params[spec.id] = text === "" && spec.blank ? null : Number(text);
    fail(spec.id, text === "" && !spec.blank ? "enter a number" : checkParam(spec, params[spec.id]));
  }
  const controllers = selectedControllers();
  fail("controllers", controllers.length ? "" : "pick at least one controller");
  return ok ? { task: $("task").value, plant: $("plant").value, seed, params, controllers } : null;
}

// The configurations of the form's experiment, one per controller, or null (messages shown).
// The first controller's configuration is the shared one if restored from a URL; the others
// copy it with their own controller, so everything else (task, plant, seed, T) is common.
function experimentConfigs() {
  const form = readForm();
  if (!form) return null;
  const first = page.shared ?? buildConfig(form, form.controllers[0]);
  const configs = form.controllers.map((c, i) => {
    if (i === 0) return first;
    const config = structuredClone(first);
    config.controller = JSON.parse(paperConfig(form.task, c, form.plant, BigInt(form.seed))).controller;
    return applyParams(config, { ...paramsOf(first), ...form.params });
  });
  // The page's work limits, then the core's own validation.
  for (const [i, config] of configs.entries()) {
    const problems = checkWork(config);
    for (const p of problems) $(`err-${p.field}`).textContent = `${form.controllers[i]}: ${p.message}`;
    if (problems.length) return null;
    try {
      configToQuery(JSON.stringify(config));
    } catch (e) {
      const message = `${form.controllers[i]}: ${e.message ?? e}`;
      // Beside the field the core names, if it is one of the form's, and in the alert.
      const spec = EXTRA.find((s) => s.core && message.includes(s.core));
      if (spec) $(`err-${spec.id}`).textContent = message;
      showAlert(message);
      return null;
    }
  }
  return { controllers: form.controllers, configs };
}

// Sets the form from a configuration (and the controllers to show).
function setForm(config, controllers) {
  $("task").value = config.task.kind;
  // The plant preset whose settings equal the configuration's, if any.
  const plant = PLANTS.find((p) => JSON.stringify(JSON.parse(paperConfig(config.task.kind, "mpc", p, 0n)).plant) === JSON.stringify(config.plant));
  const byEstimator = PLANTS.find((p) => p !== "ideal" && JSON.parse(paperConfig(config.task.kind, "mpc", p, 0n)).plant.estimator.kind === config.plant.estimator?.kind);
  $("plant").value = plant ?? byEstimator ?? "lab";
  $("seed").value = String(config.seed);
  const params = paramsOf(config);
  for (const spec of PARAMS) if (params[spec.id] !== undefined) $(spec.id).value = String(params[spec.id]);
  for (const spec of EXTRA) setField(spec.id, params[spec.id]);
  for (const box of document.querySelectorAll("input[name=controller]")) box.checked = controllers.includes(box.value);
}

// ---- the worker ------------------------------------------------------------------------

const worker = new Worker(new URL("./worker.js", import.meta.url), { type: "module" });
const workerReady = new Promise((resolve) => {
  worker.addEventListener("message", ({ data }) => { if (data.type === "ready") resolve(); });
});
const csvWaiters = new Map();

worker.onmessage = ({ data }) => {
  switch (data.type) {
    case "progress":
      $("progress").max = data.total || 1;
      $("progress").value = data.done;
      $("status").textContent = `${data.done} / ${data.total} steps`;
      view.showStates(data.states);
      break;
    case "result":
      page.runs = data.runs;
      showResults();
      setState(data.runs.every((r) => r.finished) ? "done" : "paused");
      $("status").textContent = page.state === "done" ? `done: ${data.total} steps` : `paused at ${data.done} / ${data.total}`;
      break;
    case "swarm":
      swarm.show(data);
      break;
    case "csv":
      csvWaiters.get(data.id)?.(data.text);
      csvWaiters.delete(data.id);
      break;
    case "error":
      showAlert(`The run failed: ${data.message}`);
      setState("error");
      break;
  }
};

// Starts the form's experiment in the worker (paused: only prepare it, for the step button).
function start(paused = false) {
  const experiment = experimentConfigs();
  if (!experiment) return false;
  showAlert("");
  stopReplay();
  page.controllers = experiment.controllers;
  page.configs = experiment.configs;
  page.runs = [];
  const colors = page.controllers.map((c) => COLORS[c]);
  view.setRobots(colors);
  view.setTraces([], colors);
  swarm.setControllers(page.controllers.filter((c) => SWARMS.includes(c)), COLORS, experiment.configs[0].period);
  plots.clear();
  $("metrics").tBodies[0].replaceChildren();
  $("legend").innerHTML = page.controllers.map((c, i) => `<span><i style="background:${COLORS[c]}"></i>${c}${i ? " (ghost)" : ""}</span>`).join("");
  worker.postMessage({
    type: "start",
    paused,
    runs: experiment.controllers.map((controller, i) => ({ controller, json: JSON.stringify(experiment.configs[i]) })),
  });
  setState(paused ? "paused" : "running");
  swarm.follow(null); // the swarm of the experiment's next step (after "start" reaches the worker)
  return true;
}

// ---- results -----------------------------------------------------------------------------

function formatMetric(value) {
  return typeof value === "number" && Number.isFinite(value) ? value.toFixed(4) : "—";
}

function showResults() {
  const colors = page.runs.map((r) => COLORS[r.controller]);
  // The metrics table, one row per controller, as the command line prints it.
  const rows = page.runs.map(({ controller, metrics }) => {
    const tr = document.createElement("tr");
    const name = document.createElement("th");
    name.scope = "row";
    name.innerHTML = `<span class="swatch" style="background:${COLORS[controller]}"></span>${controller}`;
    tr.append(name);
    for (const m of METRICS) {
      const td = document.createElement("td");
      td.dataset.metric = m;
      td.dataset.controller = controller;
      td.dataset.value = metrics[m] ?? "";
      td.textContent = formatMetric(metrics[m]);
      tr.append(td);
    }
    return tr;
  });
  $("metrics").tBodies[0].replaceChildren(...rows);
  plots.draw(page.runs, colors);
  view.setReference(page.runs[0].reference);
  view.setTraces(page.runs, colors);
  const steps = Math.max(...page.runs.map((r) => r.columns.time.length));
  $("replay-pos").max = String(Math.max(0, steps - 1));
  $("replay-pos").value = String(Math.max(0, steps - 1));
  view.showStep(page.runs, steps - 1);
  $("export-controller").replaceChildren(...page.runs.map((r) => new Option(r.controller, r.controller)));
  if (page.state === "running") startReplay();
  // The swarm of the step shown: the replay's first, or (paused) the last step taken.
  swarm.follow(replay ? replay.from : steps - 1, page.state !== "running");
}

// ---- replay at 60 fps --------------------------------------------------------------------

let replay = null; // {start, from} while playing

function startReplay() {
  if (!page.runs.length) return;
  const last = Number($("replay-pos").max);
  replay = { start: performance.now(), from: Number($("replay-pos").value) >= last ? 0 : Number($("replay-pos").value) };
  $("replay").textContent = "Stop";
  requestAnimationFrame(replayFrame);
}

function stopReplay() {
  replay = null;
  $("replay").textContent = "Replay";
}

function replayFrame(now) {
  if (!replay || !page.runs.length) return;
  const period = page.configs[0].period;
  const speed = Number($("replay-speed").value);
  const last = Number($("replay-pos").max);
  // A fractional step: the 3D view moves smoothly between the logged samples.
  const k = Math.min(replay.from + Math.max(0, now - replay.start) / 1000 * speed / period, last);
  const step = Math.floor(k);
  if ($("replay-pos").valueAsNumber !== step) $("replay-pos").value = String(step);
  view.showStep(page.runs, k);
  swarm.follow(step);
  if (k >= last) stopReplay();
  else requestAnimationFrame(replayFrame);
}

// ---- sharing and export --------------------------------------------------------------------

function shareQuery() {
  const query = configToQuery(JSON.stringify(page.configs[0]));
  const others = page.controllers.slice(1);
  return others.length ? `${query}&compare=${others.join(",")}` : query;
}

async function share() {
  if (!page.configs.length && !experimentConfigs()) return;
  if (!page.configs.length) {
    const e = experimentConfigs();
    page.controllers = e.controllers;
    page.configs = e.configs;
  }
  const url = `${location.origin}${location.pathname}?${shareQuery()}`;
  history.replaceState(null, "", url);
  $("share-url").value = url;
  try {
    await navigator.clipboard.writeText(url);
    $("status").textContent = "link copied to the clipboard";
  } catch {
    $("status").textContent = "link in the box beside Share (the clipboard is not available)";
  }
}

// Restores an experiment from the page's URL query; returns whether one was restored.
function restoreFromUrl() {
  const query = location.search.slice(1);
  if (!query) return false;
  const pairs = query.split("&");
  const compare = pairs.find((p) => p.startsWith("compare="));
  const core = pairs.filter((p) => !p.startsWith("compare=")).join("&");
  try {
    const config = JSON.parse(queryToConfig(core));
    const others = compare ? decodeURIComponent(compare.slice("compare=".length)).split(",").filter(Boolean) : [];
    for (const c of others) if (!CONTROLLERS.includes(c)) throw new Error(`unknown controller '${c}' in compare`);
    const first = controllerName(config.controller);
    const controllers = [first, ...others.filter((c) => c !== first)];
    const problems = checkWork(config);
    if (problems.length) throw new Error(problems[0].message);
    setForm(config, controllers);
    page.shared = config;
    // The checkboxes list controllers in a fixed order; keep the shared one first.
    page.sharedOrder = controllers;
    return true;
  } catch (e) {
    showAlert(`This shared link could not be read (${e.message ?? e}); showing the default experiment instead.`);
    return false;
  }
}

function controllerName(controller) {
  if (controller.kind === "nonlinear") return "qpso-nmpc";
  return { qp: "mpc", pso: "pso-mpc", qpso: "qpso-mpc" }[controller.solver.kind];
}

function download(name, href) {
  const a = document.createElement("a");
  a.href = href;
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
}

let csvId = 0;
async function exportCsv() {
  const controller = $("export-controller").value;
  const id = ++csvId;
  const text = await new Promise((resolve) => { csvWaiters.set(id, resolve); worker.postMessage({ type: "csv", controller, id }); });
  const url = URL.createObjectURL(new Blob([text], { type: "text/csv" }));
  download(`cdcr-${page.configs[0].task.kind}-${controller}.csv`, url);
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// ---- start-up ------------------------------------------------------------------------------

let view, plots, swarm;

async function main() {
  await init();
  buildForm();
  view = new RobotView($("view"));
  page.view = view;
  view.warmUp(CONTROLLERS.map((c) => COLORS[c]));
  swarm = new SwarmView($("swarm"), $("swarm-status"), $("swarm-controller"), $("swarm-zoom"),
    (controller, step, id) => worker.postMessage({ type: "swarm", controller, step, id }));
  page.swarm = swarm;
  plots = new Plots({ error: $("plot-error"), theta: $("plot-theta"), alpha: $("plot-alpha"), cables: $("plot-cables"), solver: $("plot-solver") });

  for (const box of document.querySelectorAll("input[name=controller]")) {
    if (box.checked) tickOrder.push(box.value);
    box.addEventListener("change", () => {
      const i = tickOrder.indexOf(box.value);
      if (i >= 0) tickOrder.splice(i, 1);
      if (box.checked) tickOrder.push(box.value);
    });
  }

  document.addEventListener("click", () => page.clicks.push(performance.now()), true);
  $("run").onclick = () => {
    if (page.state === "paused" && page.runs.length && page.runs.some((r) => !r.finished)) {
      worker.postMessage({ type: "resume" });
      setState("running");
    } else start(false);
  };
  $("pause").onclick = () => worker.postMessage({ type: "pause" });
  $("step").onclick = () => {
    if (page.state !== "paused" && !start(true)) return;
    worker.postMessage({ type: "step", count: 1 });
  };
  $("reset").onclick = () => {
    worker.postMessage({ type: "reset" });
    stopReplay();
    page.runs = [];
    page.configs = [];
    plots.clear();
    swarm.reset();
    $("metrics").tBodies[0].replaceChildren();
    view.setRobots(selectedControllers().map((c) => COLORS[c]));
    $("progress").value = 0;
    $("status").textContent = "reset";
    setState("idle");
  };
  $("share").onclick = share;
  $("reset-view").onclick = () => view.resetView();
  $("drawing").value = view.drawing;
  $("drawing").onchange = () => view.setDrawing($("drawing").value);
  $("replay").onclick = () => (replay ? stopReplay() : startReplay());
  $("replay-pos").oninput = () => {
    stopReplay();
    view.showStep(page.runs, Number($("replay-pos").value));
    swarm.follow(Number($("replay-pos").value), true);
  };
  $("export-csv").onclick = exportCsv;
  $("export-png").onclick = () => {
    const png = plots.png($("png-plot").value);
    if (png) download(`cdcr-${$("png-plot").value}.png`, png);
  };

  initRig({ view, experiment: () => experimentConfigs()?.configs[0] ?? null }).catch((e) => console.warn("rig panel:", e));
  const restored = restoreFromUrl();
  if (restored) tickOrder.splice(0, tickOrder.length, ...page.sharedOrder);
  await workerReady;
  setState("idle");
  page.readyAt = performance.now(); // time to interactive, from navigation start (measure.mjs)
  $("status").textContent = "ready";
  if (restored) start(false);
}

main().catch((e) => {
  showAlert(`The page could not start: ${e.message ?? e}`);
  setState("error");
});
