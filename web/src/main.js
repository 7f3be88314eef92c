// The teaching page: the form, the worker that runs the experiments, the 3D replay, the plots,
// the metrics table and sharing by URL.
import init, { configToQuery, queryToConfig, paperConfig, describeConfig, validateConfig } from "../pkg/cdcr_wasm.js";
import { TASKS, CONTROLLERS, PLANTS, SWARMS, PARAMS, EXTRA, loadNames, applyParams, paramsOf, extrasOf, checkParam, checkWork, fieldOf, rangeOf } from "./config.js";
import { RobotView } from "./scene.js";
import { Plots } from "./plots.js";
import { initRig, withCode } from "./rig.js";
import { SwarmView } from "./swarm.js";
import { worker, workerReady, wasmModule } from "./boot.js";
import { LESSONS, lessonOf, lessonLink } from "./lessons.js";
import { parseLog, periodOf, listRuns, fetchRun } from "./recorded.js";

const $ = (id) => document.getElementById(id);
const COLORS = { "qpso-mpc": "#1f77b4", "pso-mpc": "#d62728", mpc: "#2ca02c", "qpso-nmpc": "#9467bd", recorded: "#ff7f0e" };
const METRICS = ["mean_error_cm", "std_error_cm", "max_error_cm", "response_time_s", "solver_time_median_us"];
const HELD_EXACTLY = 2n ** 53n; // a whole number above it is not held exactly by a JavaScript number
const SEED_RANGE = "a whole number from 0 to 2⁵³−1 (9007199254740991)";

// Page state, also exposed as window.cdcr for the tests.
const page = {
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

};
window.cdcr = page;

// What the core says a configuration (object) is: {task, controller, plant_preset, plant_base, swarm}.
const describe = (config) => JSON.parse(describeConfig(JSON.stringify(config)));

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
  const base = JSON.parse(paperConfig("circle", "qpso-mpc", "ideal", 0n));
  const defaults = paramsOf(base);
  // The core's range of each field, as a hint of the number box (the core checks it: a value
  // outside is sent to the core, whose reason is shown beside the field).
  const bounds = (spec) => {
    const range = rangeOf(spec, base);
    return range ? ` min="${range.min}" max="${range.max}"` : "";
  };
  for (const spec of PARAMS) {
    const label = document.createElement("label");
    label.innerHTML = `${spec.label}
      <input id="${spec.id}" type="number" step="${spec.int ? 1 : "any"}"${bounds(spec)} value="${defaults[spec.id]}">
      <span class="field-error" id="err-${spec.id}"></span>`;
    $("params").append(label);
  }
  for (const spec of EXTRA) {
    const label = document.createElement("label");
    label.innerHTML = `${spec.label}
      <input id="${spec.id}" type="number" step="any"${bounds(spec)}${spec.blank ? ` placeholder="${spec.placeholder ?? "unlimited"}"` : ""}>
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

// A whole-number field's value: a Number, or an error message (empty, rejected by the number
// box, fractional, negative, or above what a JavaScript number holds exactly).
function readWhole(input) {
  if (input.validity.badInput) return { error: `not a number this box can hold: ${SEED_RANGE}` };
  const text = input.value.trim();
  if (text === "") return { error: `enter ${SEED_RANGE}` };
  if (!/^\d+$/.test(text)) return { error: SEED_RANGE };
  if (BigInt(text) > HELD_EXACTLY) return { error: `${text} is above 2⁵³−1, the largest seed this page holds exactly (the command line takes any 64-bit seed)` };
  return { value: Number(text) };
}

// Shows (or clears) a field's message, tied to its input (aria-invalid, aria-describedby),
// and unfolds the group it is in.
function markField(id, message) {
  const error = $(`err-${id}`);
  error.textContent = message;
  const input = $(id);
  if (!input || input.tagName === "DIV") return;
  if (message) {
    input.setAttribute("aria-invalid", "true");
    const group = input.closest("details");
    if (group) { group.open = true; group.classList.add("invalid"); }
  } else input.removeAttribute("aria-invalid");
  const described = new Set((input.getAttribute("aria-describedby") ?? "").split(/\s+/).filter(Boolean));
  described.add(`err-${id}`);
  input.setAttribute("aria-describedby", [...described].join(" "));
}

// The label text of a field, for the summary beside Run.
function fieldName(id) {
  if (id === "controllers") return "Controllers";
  const label = $(id)?.closest("label");
  return (label?.firstChild?.textContent ?? id).trim();
}

// The summary beside Run of why it did not run, each problem linked to its field.
function showRunProblems(problems) {
  const box = $("run-problems");
  box.replaceChildren();
  box.hidden = !problems.length;
  if (!problems.length) return;
  box.append(`Not run: ${problems.length === 1 ? "one setting needs" : `${problems.length} settings need`} attention — `);
  problems.forEach(({ id, message }, i) => {
    if (i) box.append("; ");
    const a = document.createElement("a");
    a.href = `#${id}`;
    a.textContent = fieldName(id);
    a.onclick = (e) => { e.preventDefault(); $(id)?.closest("details")?.setAttribute("open", ""); $(id)?.focus(); };
    box.append(a, `: ${message}`);
  });
  $("status").textContent = "not run";
}

// Reads and checks the form; returns {task, plant, seed, params, controllers} or null, with a
// message beside each bad field and a summary beside Run.
function readForm() {
  const problems = [];
  for (const group of document.querySelectorAll("details.group")) group.classList.remove("invalid");
  const fail = (id, message) => { markField(id, message); if (message) problems.push({ id, message }); };
  const seedRead = readWhole($("seed"));
  fail("seed", seedRead.error ?? "");
  const seed = seedRead.value;
  const params = {};
  for (const spec of PARAMS) {
    params[spec.id] = Number($(spec.id).value);
    fail(spec.id, $(spec.id).validity.badInput ? "not a number this box can hold" : $(spec.id).value === "" ? "enter a number" : checkParam(spec, params[spec.id]));
  }
  for (const spec of EXTRA) {
    const input = $(spec.id);
    const text = input.value.trim();
    if (input.validity.badInput) { fail(spec.id, "not a number this box can hold"); continue; }
    if (spec.int && spec.blank && text !== "") {
      const whole = readWhole(input);
      params[spec.id] = whole.value ?? NaN;
      fail(spec.id, whole.error ?? checkParam(spec, params[spec.id]));
      continue;
    }
    params[spec.id] = text === "" && spec.blank ? null : Number(text);
    fail(spec.id, text === "" && !spec.blank ? "enter a number" : checkParam(spec, params[spec.id]));
  }
  const controllers = selectedControllers();
  fail("controllers", controllers.length ? "" : "pick at least one controller");
  showRunProblems(problems);
  return problems.length ? null : { task: $("task").value, plant: $("plant").value, seed, params, controllers };
}

// Copies the settings every controller has (horizon, weights, bounds) from one controller
// configuration into another, whole, so per-axis values the form does not show stay exact.
function carrySettings(from, to) {
  for (const key of ["horizon", "weights", "bounds"]) {
    if (from[key] && to[key] && JSON.stringify(Object.keys(from[key])) === JSON.stringify(Object.keys(to[key]))) {
      to[key] = structuredClone(from[key]);
    }
  }
}

// The first controller's configuration from the form: the paper's, or, after a shared link,
// the link's configuration (as long as its task and plant are still chosen) with the form's
// edits applied, so an edit to one field leaves the others exactly as the link gave them.
function firstConfig(form) {
  const controller = form.controllers[0];
  const config = JSON.parse(paperConfig(form.task, controller, form.plant, BigInt(form.seed)));
  const base = page.base;
  if (base && base.task.kind === form.task) {
    for (const key of Object.keys(base)) {
      if (!["seed", "controller", "plant"].includes(key)) config[key] = structuredClone(base[key]);
    }
    if (form.plant === page.basePlant) config.plant = structuredClone(base.plant);
    if (describe(base).controller === controller) config.controller = structuredClone(base.controller);
    else carrySettings(base.controller, config.controller);
  }
  return applyParams(config, form.params);
}

// The configurations of the form's experiment, one per controller, or null (messages shown).
// The first controller's configuration is the shared one if restored from a URL; the others
// copy it with their own controller, so everything else (task, plant, seed, T) is common.
function experimentConfigs() {
  page.problem = null;
  const form = readForm();
  if (!form) return null;
  const first = page.shared ?? firstConfig(form);
  const configs = form.controllers.map((c, i) => {
    if (i === 0) return first;
    const config = structuredClone(first);
    config.controller = JSON.parse(paperConfig(form.task, c, form.plant, BigInt(form.seed))).controller;
    carrySettings(first.controller, config.controller);
    return applyParams(config, { ...paramsOf(first), ...form.params });
  });
  // The page's work limits, then the core's own validation.
  for (const [i, config] of configs.entries()) {
    const problems = checkWork(config);
    for (const p of problems) markField(p.field, `${form.controllers[i]}: ${p.message}`);
    if (problems.length) {
      showRunProblems(problems.map((p) => ({ id: p.field, message: `${form.controllers[i]}: ${p.message}` })));
      return null;
    }
    const problem = JSON.parse(validateConfig(JSON.stringify(config)));
    if (problem) {
      // Beside the field whose JSON path the core names, if it is one of the form's, and in
      // the alert.
      page.problem = problem;
      const spec = fieldOf(config, problem.path);
      const message = `${form.controllers[i]}: ${problem.message}`;
      if (spec) {
        const range = rangeOf(spec, config, problem.path);
        const bounds = range ? ` (between ${range.min} and ${range.max})` : "";
        markField(spec.id, `${form.controllers[i]}: ${problem.path}: ${problem.reason}${bounds}`);
      }
      showRunProblems([{ id: spec?.id ?? "task", message }]);
      showAlert(message);
      return null;
    }
  }
  return { controllers: form.controllers, configs };
}

// Sets the form from a configuration (and the controllers to show).
function setForm(config, controllers) {
  $("task").value = config.task.kind;
  // The plant preset the configuration's plant is written relative to (the core's: the
  // preset equal to it, else one with its estimator, else lab).
  $("plant").value = describe(config).plant_base;
  page.basePlant = $("plant").value;
  $("seed").value = String(config.seed);
  const params = paramsOf(config);
  for (const spec of PARAMS) if (params[spec.id] !== undefined) $(spec.id).value = String(params[spec.id]);
  for (const spec of EXTRA) setField(spec.id, params[spec.id]);
  for (const box of document.querySelectorAll("input[name=controller]")) box.checked = controllers.includes(box.value);
}

// ---- the worker ------------------------------------------------------------------------

const csvWaiters = new Map();

worker.onmessage = ({ data }) => {
  // Progress, results and failures of an experiment since replaced or reset are dropped.
  if (["progress", "result", "error"].includes(data.type) && data.run !== page.runId) return;
  switch (data.type) {
    case "progress":
      $("progress").max = data.total || 1;
      $("progress").value = data.done;
      $("status").textContent = `${page.recorded ? "predicting: " : ""}${data.done} / ${data.total} steps`;
      if (!page.recorded) view.showStates(data.states);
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
// An edit in explore mode (`explore`: the edit's performance.now()) supersedes the run in
// flight and keeps the last results on screen until the new ones replace them.
function start(paused = false, explore = null) {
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
  view.setRobots(colors);
  if (!page.exploring) {
    view.setTraces([], colors);
    plots.clear();
    $("metrics").tBodies[0].replaceChildren();
  }
  swarm.setControllers(page.controllers.filter((c) => SWARMS.includes(c)), COLORS, experiment.configs[0].period);
  $("legend").innerHTML = page.controllers.map((c, i) => `<span><i style="background:${COLORS[c]}"></i>${c}${i ? " (ghost)" : ""}</span>`).join("");
  page.runId++;
  worker.postMessage({
    type: "start",
    run: page.runId,
    paused,
    runs: experiment.controllers.map((controller, i) => ({ controller, json: JSON.stringify(experiment.configs[i]) })),
  });
  setState(paused ? "paused" : "running");
  swarm.follow(null); // the swarm of the experiment's next step (after "start" reaches the worker)
  return true;
}

// ---- results -----------------------------------------------------------------------------

// A number to `digits` significant figures, without an exponent or grouping.
const significant = (value, digits) =>
  new Intl.NumberFormat("en-US", { maximumSignificantDigits: digits, useGrouping: false }).format(value);

// The cells of one metric column: 3 significant figures, more (up to 17) where two controllers
// differ below that, so different values never print the same. Solver times are rounded to
// the timer's resolution first (they cannot be known better).
function formatColumn(values, metric, resolutionUs = page.timerResolutionUs) {
  const shown = values.map((v) => {
    if (typeof v !== "number" || !Number.isFinite(v)) return null;
    if (metric === "solver_time_median_us" && resolutionUs) return Math.round(v / resolutionUs) * resolutionUs;
    return v;
  });
  return shown.map((v) => {
    if (v === null) return "—";
    if (metric === "solver_time_median_us" && resolutionUs) {
      const decimals = Math.max(0, -Math.floor(Math.log10(resolutionUs) + 1e-9));
      return v.toFixed(decimals);
    }
    let digits = 3;
    while (digits < 17 && shown.some((w) => w !== null && w !== v && significant(w, digits) === significant(v, digits))) digits++;
    return significant(v, digits);
  });
}

function showResults() {
  const colors = page.runs.map((r) => COLORS[r.controller]);
  // The metrics table, one row per controller, as the command line prints it.
  const cells = Object.fromEntries(METRICS.map((m) => [m, formatColumn(page.runs.map((r) => r.metrics[m]), m)]));
  const rows = page.runs.map(({ controller, label, metrics }, row) => {
    const tr = document.createElement("tr");
    const name = document.createElement("th");
    name.scope = "row";
    name.innerHTML = `<span class="swatch" style="background:${COLORS[controller]}"></span>`;
    name.append(label ?? controller);
    tr.append(name);
    for (const m of METRICS) {
      const td = document.createElement("td");
      td.dataset.metric = m;
      td.dataset.controller = controller;
      td.dataset.value = metrics[m] ?? "";
      td.textContent = cells[m][row];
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
  if (page.state === "running" && !page.exploring) startReplay();
  // The swarm of the step shown: the replay's first, or (paused) the last step taken.
  // (In explore mode the first step's: the last would have the worker run the whole
  // experiment again before it can take the next edit.)
  swarm.follow(page.exploring ? 0 : replay ? replay.from : steps - 1, page.state !== "running");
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

// The controllers of a `compare=` list: each known to the core, each once (in order, without
// the shared link's own), so the list can never ask for more runs than there are controllers.
function compareList(text, first) {
  const names = text.split(",").filter(Boolean);
  const out = [];
  for (const c of names) {
    if (!CONTROLLERS.includes(c)) {
      const shown = c.length > 40 ? `${c.slice(0, 40)}…` : c;
      throw new Error(`unknown controller '${shown}' in compare (the controllers are ${CONTROLLERS.join(", ")})`);
    }
    if (c !== first && !out.includes(c)) out.push(c);
  }
  return out;
}

// ---- lessons -------------------------------------------------------------------------------

function buildLessons() {
  $("lesson-list").replaceChildren(...LESSONS.map((lesson) => {
    const li = document.createElement("li");
    const a = document.createElement("a");
    a.href = lessonLink(lesson);
    a.textContent = lesson.title;
    a.dataset.lesson = lesson.id;
    li.append(a);
    return li;
  }));
  // A lesson's links open it here (the address bar shows the link to share).
  document.addEventListener("click", (e) => {
    const a = e.target.closest?.("a[href^='?lesson=']");
    if (!a || e.button !== 0 || e.ctrlKey || e.metaKey || e.shiftKey) return;
    e.preventDefault();
    try {
      const opened = lessonOf(a.getAttribute("href"));
      history.pushState(null, "", a.getAttribute("href"));
      runLesson(opened);
    } catch (error) {
      showAlert(String(error.message ?? error));
    }
  });
}

// Sets the page up for a lesson's variant: the form as the variant says (the paper's
// experiment with the variant's parameters), the lesson's groups of controls open and the
// others folded, explore mode as the lesson wants, and the lesson's text beside Run.
function openLesson({ lesson, variant, k }) {
  const config = JSON.parse(paperConfig(variant.task, variant.controllers[0], variant.plant, 0n));
  const params = paramsOf(config);
  for (const [key, value] of Object.entries(variant.params)) {
    // `name_times`: the paper's value of `name` times this.
    if (key.endsWith("_times")) params[key.slice(0, -"_times".length)] *= value;
    else params[key] = value;
  }
  applyParams(config, params);
  setForm(config, variant.controllers);
  $("plant").value = variant.plant;
  page.basePlant = variant.plant;
  tickOrder.splice(0, tickOrder.length, ...variant.controllers);
  page.shared = null;
  page.base = null;
  for (const group of document.querySelectorAll("details.group")) group.open = lesson.groups.includes(group.id);
  $("explore").checked = Boolean(lesson.explore);
  $("lesson").hidden = false;
  $("lesson").dataset.lesson = lesson.id;
  $("lesson").dataset.variant = String(k);
  $("lesson-title").textContent = lesson.title;
  $("lesson-text").textContent = lesson.text.replace(/\s+/g, " ").trim();
  $("lesson-variants").replaceChildren(...lesson.variants.flatMap((v, i) => {
    const a = document.createElement("a");
    a.href = lessonLink(lesson, i);
    a.textContent = v.label;
    if (i === k) a.setAttribute("aria-current", "page");
    return i ? [" · ", a] : [a];
  }));
  $("lesson-menu").open = false;
  page.lesson = { id: lesson.id, variant: k };
}

// Opens a lesson's variant and runs it (the swarm lesson: prepares it and takes one step).
function runLesson(opened) {
  openLesson(opened);
  if (opened.lesson.step) {
    if (start(true)) worker.postMessage({ type: "step", count: 1 });
  } else start(false);
}

// Restores an experiment from the page's URL query; returns whether one was restored.
function restoreFromUrl() {
  const params = new URLSearchParams(location.search);
  if ([...params.keys()].length === 0) return false;
  const compare = params.get("compare");
  params.delete("compare");
  try {
    const json = queryToConfig(params.toString());
    const config = JSON.parse(json);
    const first = describe(config).controller;
    const controllers = [first, ...(compare !== null ? compareList(compare, first) : [])];
    const problems = checkWork(config);
    if (problems.length) throw new Error(problems[0].message);
    setForm(config, controllers);
    page.shared = config;
    page.base = config;
    // The checkboxes list controllers in a fixed order; keep the shared one first.
    page.sharedOrder = controllers;
    return true;
  } catch (e) {
    showAlert(`This shared link could not be read (${e.message ?? e}); showing the default experiment instead.`);
    return false;
  }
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
  if (controller === "recorded" && page.recorded) {
    const url = URL.createObjectURL(new Blob([page.recorded.text], { type: "text/csv" }));
    download(`cdcr-${page.recorded.label.replace(/[^\w-]+/g, "-")}.csv`, url);
    setTimeout(() => URL.revokeObjectURL(url), 1000);
    return;
  }
  const id = ++csvId;
  const text = await new Promise((resolve) => { csvWaiters.set(id, resolve); worker.postMessage({ type: "csv", controller, id }); });
  const url = URL.createObjectURL(new Blob([text], { type: "text/csv" }));
  download(`cdcr-${page.configs[0].task.kind}-${controller}.csv`, url);
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// Explore mode: an edit re-runs the experiment once the edit's events are all handled (a
// plant change loads its preset on "change", after "input"); edits within one task are one run.
let exploreTimer = null;
function exploreSoon() {
  if (!$("explore").checked || page.state === "loading") return;
  const edit = performance.now();
  clearTimeout(exploreTimer);
  exploreTimer = setTimeout(() => {
    exploreTimer = null;
    start(false, edit);
  }, 0);
}

// Stops and forgets the experiment in flight (its late messages are dropped: a new run id).
function resetRun(status) {
  page.runId++;
  worker.postMessage({ type: "reset" });
  stopReplay();
  page.runs = [];
  page.configs = [];
  plots.clear();
  swarm.reset();
  $("metrics").tBodies[0].replaceChildren();
  view.setRobots(selectedControllers().map((c) => COLORS[c]));
  $("progress").max = 1;
  $("progress").value = 0;
  $("status").textContent = status;
  setState("idle");
}

// ---- recorded runs ---------------------------------------------------------------------------

// Replays a recorded log (`parseLog`'s) in the 3D view, the plots and the table, beside the
// prediction of its configuration when it has one (a rig run's, from the bridge): the worker
// simulates that configuration, and the recorded run is drawn first (solid), the prediction
// as its ghost.
function openRecorded({ log, config, label, text }) {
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
    view.setRobots([COLORS.recorded]);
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
  view.setRobots([COLORS.recorded, COLORS[controller]]);
  legend([["recorded", label], [controller, `predicted: ${controller} (ghost)`]]);
  swarm.setControllers(SWARMS.includes(controller) ? [controller] : [], COLORS, config.period);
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
async function openFile(file) {
  try {
    const text = await file.text();
    openRecorded({ log: parseLog(text), config: null, label: `recorded: ${file.name}`, text });
  } catch (e) {
    showAlert(`${file.name} could not be replayed: ${e.message ?? e}`);
  }
}

// The bridge's recorded runs in the chooser (hidden when the page is not served by a bridge);
// returns whether the page is served by one.
async function refreshRecorded() {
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

async function openBridgeRun() {
  const id = Number($("recorded-runs").value);
  if (!Number.isInteger(id)) return;
  try {
    const { detail, log, text } = await fetchRun((path) => withCode(path), id);
    openRecorded({ log, config: detail.config, label: `rig run ${id} (${detail.status})`, text });
  } catch (e) {
    showAlert(`Rig run ${id} could not be replayed: ${e.message ?? e}`);
  }
}

// ---- start-up ------------------------------------------------------------------------------

let view, plots, swarm;

async function main() {
  performance.mark("cdcr:main");
  await init({ module_or_path: await wasmModule });
  performance.mark("cdcr:core");
  loadNames();
  buildForm();
  view = new RobotView($("view"));
  page.view = view;
  performance.mark("cdcr:view");
  view.setRobots([COLORS[CONTROLLERS[0]]]); // the robot, straight, before any run
  swarm = new SwarmView($("swarm"), $("swarm-status"), $("swarm-controller"), $("swarm-zoom"),
    (controller, step, id) => worker.postMessage({ type: "swarm", controller, step, id }));
  page.swarm = swarm;
  plots = new Plots({ error: $("plot-error"), theta: $("plot-theta"), alpha: $("plot-alpha"), cables: $("plot-cables"), solver: $("plot-solver") });
  page.plots = plots;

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
  $("share").onclick = share;
  $("reset-view").onclick = () => view.resetView();
  $("drawing").value = view.drawing;
  $("drawing").onchange = () => { view.chosen = true; view.setDrawing($("drawing").value); };
  $("replay").onclick = () => (replay ? stopReplay() : startReplay());
  $("replay-pos").oninput = () => {
    stopReplay();
    view.showStep(page.runs, Number($("replay-pos").value));
    swarm.follow(Number($("replay-pos").value), true);
  };
  $("export-csv").onclick = exportCsv;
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
  $("export-png").onclick = () => {
    const png = plots.png($("png-plot").value);
    if (png) download(`cdcr-${$("png-plot").value}.png`, png);
  };

  initRig({ view, experiment: () => experimentConfigs()?.configs[0] ?? null }).catch((e) => console.warn("rig panel:", e));
  // On a bridge, the chooser follows the run log (a run on the rig adds one).
  refreshRecorded().then((bridge) => { if (bridge) setInterval(refreshRecorded, 5000); });
  buildLessons();
  let lesson = null;
  try {
    lesson = lessonOf(location.search);
  } catch (e) {
    showAlert(`This lesson link could not be read (${e.message ?? e}); showing the default experiment instead.`);
  }
  const restored = !lesson && new URLSearchParams(location.search).get("lesson") === null && restoreFromUrl();
  if (restored) tickOrder.splice(0, tickOrder.length, ...page.sharedOrder);
  if (lesson) openLesson(lesson);
  page.timerResolutionUs = (await workerReady).timerResolutionUs;
  setState("idle");
  page.readyAt = performance.now(); // time to interactive, from navigation start (measure.mjs)
  $("status").textContent = "ready";
  // WebGL where there is a GPU, decided now that the page is up (RobotView.settleDrawing).
  setTimeout(() => { $("drawing").value = view.settleDrawing(CONTROLLERS.map((c) => COLORS[c])); }, 0);
  if (restored) start(false);
  if (lesson) runLesson(lesson);
}

main().catch((e) => {
  showAlert(`The page could not start: ${e.message ?? e}`);
  setState("error");
});
