// The page's form: built from the core's catalogue (config.js), read and checked field by
// field with the reason beside each bad field and a summary beside Run, set from a
// configuration, and the order the controllers were ticked in.
import { paperConfig, describeConfig } from "../../pkg/cdcr_wasm.js";
import { TASKS, CONTROLLERS, PLANTS, PARAMS, EXTRA, paramsOf, extrasOf, checkParam, rangeOf } from "../config.js";
import { page, ui, COLORS, $ } from "./state.js";

const HELD_EXACTLY = 2n ** 53n; // a whole number above it is not held exactly by a JavaScript number
const SEED_RANGE = "a whole number from 0 to 2⁵³−1 (9007199254740991)";

// What the core says a configuration (object) is: {task, controller, plant_preset, plant_base, swarm}.
export const describe = (config) => JSON.parse(describeConfig(JSON.stringify(config)));

export function buildForm() {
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

export function setField(id, value) {
  if (value !== undefined) $(id).value = value === null ? "" : String(value);
}

// Keeps ui.tickOrder: the controllers in the order they were ticked.
export function trackTicks() {
  for (const box of document.querySelectorAll("input[name=controller]")) {
    if (box.checked) ui.tickOrder.push(box.value);
    box.addEventListener("change", () => {
      const i = ui.tickOrder.indexOf(box.value);
      if (i >= 0) ui.tickOrder.splice(i, 1);
      if (box.checked) ui.tickOrder.push(box.value);
    });
  }
}

// The ticked controllers, in the order they were ticked (ui.tickOrder).
export function selectedControllers() {
  const ticked = [...document.querySelectorAll("input[name=controller]:checked")].map((c) => c.value);
  return [...ui.tickOrder.filter((c) => ticked.includes(c)), ...ticked.filter((c) => !ui.tickOrder.includes(c))];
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
export function markField(id, message) {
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
export function showRunProblems(problems) {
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
export function readForm() {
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

// Sets the form from a configuration (and the controllers to show).
export function setForm(config, controllers) {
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
