// The form's experiment as the core's configurations, one per controller: the paper's, or a
// shared link's with the form's edits, checked against the page's work limits and by the core.
import { paperConfig, validateConfig } from "../../pkg/cdcr_wasm.js";
import { applyParams, paramsOf, checkWork, fieldOf, rangeOf } from "../config.js";
import { page, showAlert } from "./state.js";
import { describe, readForm, markField, showRunProblems } from "./form.js";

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
export function experimentConfigs() {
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
