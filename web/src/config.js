// Experiment configurations: the paper's base from the core (`paperConfig`), the Table 1
// parameters from the form edited into it, and the page's own limits on what it will run.
// This file keeps the form's layout only: which field writes where in the configuration's
// JSON (its JSON paths, the paths the core's errors name), its label and group, whole number
// or not, its unit. The names, defaults and ranges come from the core's catalog.
import { paperConfig, catalog } from "../pkg/cdcr_wasm.js";

// The tasks, controllers and plant presets the core knows, the controllers that optimise with
// a swarm, and the range the core enforces at each JSON path ({min, max, integer}): filled
// from the core's catalog by `loadNames` once the WebAssembly is initialised (so no list is
// kept here as well).
export const TASKS = [];
export const CONTROLLERS = [];
export const PLANTS = [];
export const SWARMS = [];
export const RANGES = new Map();

export function loadNames() {
  const core = JSON.parse(catalog());
  TASKS.splice(0, TASKS.length, ...core.tasks.map((t) => t.name));
  CONTROLLERS.splice(0, CONTROLLERS.length, ...core.controllers.map((c) => c.name));
  PLANTS.splice(0, PLANTS.length, ...core.plants.map((p) => p.name));
  SWARMS.splice(0, SWARMS.length, ...core.controllers.filter((c) => c.swarm).map((c) => c.name));
  RANGES.clear();
  for (const { path, ...range } of core.ranges) RANGES.set(path, range);
}

// Per-step and per-run swarm work the page refuses (evaluations of the cost).
export const MAX_WORK_PER_STEP = 1e5;
export const MAX_WORK_PER_RUN = 2e8;

// The JSON path of a controller configuration's swarm settings (the exact QP has none; its
// `controller.solver` has no swarm fields).
const swarmPath = (c) => (c.controller.kind === "nonlinear" ? "controller.qpso" : "controller.solver");

// The Table 1 fields of the form: id, label, integer?, the JSON paths it writes.
export const PARAMS = [
  { id: "prediction", label: "prediction horizon Mq", int: true, paths: () => ["controller.horizon.prediction"] },
  { id: "control", label: "control horizon Md", int: true, paths: () => ["controller.horizon.control"] },
  { id: "particles", label: "particles N", int: true, paths: (c) => [`${swarmPath(c)}.particles`] },
  { id: "iterations", label: "iterations", int: true, paths: (c) => [`${swarmPath(c)}.iterations`] },
  { id: "period", label: "sampling period T (s)", int: false, paths: () => ["period"] },
];

// The seed field (not a parameter of PARAMS or EXTRA: it picks the paper's configuration).
export const SEED = { id: "seed", int: true, paths: () => ["seed"] };

const DEG = Math.PI / 180;
const sym = (a, i, v) => { a.control_min[i] = -v; a.control_max[i] = v; };
const indexed = (path, ...indices) => () => indices.map((i) => `${path}.${i}`);

// The other editable settings: where each lives in the configuration (get/set, in the form's
// units; `paths`, the JSON paths it writes, the first the one whose range it shows; `unit`, the
// JSON's value of one unit of the form's), and its fieldset. `when` says whether a controller
// configuration has the setting; `blank` lets it be empty (null), shown with `placeholder`;
// `keep` leaves a plant field alone when the plant preset changes.
export const EXTRA = [
  { id: "swarm_seed", group: "swarm", label: "swarm seed (blank = the seed)", int: true, blank: true, placeholder: "the seed", paths: () => ["swarm_seed"],
    get: (c) => c.swarm_seed ?? null, set: (c, v) => { c.swarm_seed = v; } },
  { id: "eta_start", group: "swarm", label: "QPSO η start", paths: (c) => [`${swarmPath(c)}.eta_start`],
    when: (c) => swarmOf(c.controller)?.eta_start !== undefined,
    get: (c) => swarmOf(c.controller).eta_start, set: (c, v) => { swarmOf(c.controller).eta_start = v; } },
  { id: "eta_end", group: "swarm", label: "QPSO η end", paths: (c) => [`${swarmPath(c)}.eta_end`],
    when: (c) => swarmOf(c.controller)?.eta_end !== undefined,
    get: (c) => swarmOf(c.controller).eta_end, set: (c, v) => { swarmOf(c.controller).eta_end = v; } },
  { id: "w_angle", group: "weights", label: "B: θ and α weight", paths: indexed("controller.weights.state", 3, 4),
    get: (c) => c.controller.weights.state[3], set: (c, v) => { c.controller.weights.state.splice(3, 2, v, v); } },
  { id: "w_position", group: "weights", label: "B: position weight", paths: indexed("controller.weights.state", 0, 1, 2),
    get: (c) => c.controller.weights.state[0], set: (c, v) => { c.controller.weights.state.splice(0, 3, v, v, v); } },
  { id: "w_increment", group: "weights", label: "C: increment weight", paths: indexed("controller.weights.increment", 0, 1),
    get: (c) => c.controller.weights.increment[0], set: (c, v) => { c.controller.weights.increment = [v, v]; } },
  { id: "w_slack", group: "weights", label: "ρ: slack weight", paths: () => ["controller.weights.slack"],
    get: (c) => c.controller.weights.slack, set: (c, v) => { c.controller.weights.slack = v; } },
  { id: "cable_speed_max", group: "bounds", label: "cable speed max (cm/s, blank = none)", blank: true, placeholder: "none", paths: () => ["controller.bounds.cable_speed_max"],
    get: (c) => c.controller.bounds.cable_speed_max ?? null, set: (c, v) => { c.controller.bounds.cable_speed_max = v; } },
  { id: "theta_dot_max", group: "bounds", label: "|θ̇|max (rad/s)", paths: () => ["controller.bounds.control_max.0", "controller.bounds.control_min.0"],
    get: (c) => c.controller.bounds.control_max[0], set: (c, v) => sym(c.controller.bounds, 0, v) },
  { id: "alpha_dot_max", group: "bounds", label: "|α̇|max (rad/s)", paths: () => ["controller.bounds.control_max.1", "controller.bounds.control_min.1"],
    get: (c) => c.controller.bounds.control_max[1], set: (c, v) => sym(c.controller.bounds, 1, v) },
  { id: "increment_max", group: "bounds", label: "|Δw|max (rad/s)", paths: indexed("controller.bounds.increment_max", 0, 1),
    get: (c) => c.controller.bounds.increment_max[0], set: (c, v) => { c.controller.bounds.increment_max = [v, v]; } },
  { id: "theta_max", group: "bounds", label: "θ max (rad)", paths: () => ["controller.bounds.state_max.3", "controller.bounds.state_min.3"],
    get: (c) => c.controller.bounds.state_max[3], set: (c, v) => { c.controller.bounds.state_max[3] = v; } },
  { id: "output_speed", group: "plant", label: "servo speed at the output (rpm, blank = unlimited)", blank: true, paths: () => ["plant.servo.output_speed", "plant.servo.motor_speed"],
    get: (c) => outputRpm(c.plant.servo), set: (c, v) => { c.plant.servo.output_speed = v; c.plant.servo.motor_speed = null; } },
  { id: "plant_seed", group: "plant", label: "plant seed: noise and drift (blank = the seed)", int: true, blank: true, placeholder: "the seed", keep: true, paths: () => ["plant_seed"],
    get: (c) => c.plant_seed ?? null, set: (c, v) => { c.plant_seed = v; } },
  { id: "time_constant", group: "plant", label: "servo time constant (s)", paths: () => ["plant.servo.time_constant"],
    get: (c) => c.plant.servo.time_constant, set: (c, v) => { c.plant.servo.time_constant = v; } },
  { id: "backlash", group: "plant", label: "cable backlash (cm)", paths: () => ["plant.cable.backlash"],
    get: (c) => c.plant.cable.backlash, set: (c, v) => { c.plant.cable.backlash = v; } },
  { id: "orientation_noise", group: "plant", label: "IMU orientation noise (°)", unit: DEG, paths: () => ["plant.imu.orientation_noise"],
    get: (c) => c.plant.imu.orientation_noise / DEG, set: (c, v) => { c.plant.imu.orientation_noise = v * DEG; } },
  { id: "mismatch_length", group: "plant", label: "length mismatch (fraction)", paths: () => ["plant.mismatch.length"],
    get: (c) => c.plant.mismatch.length, set: (c, v) => { c.plant.mismatch.length = v; } },
  { id: "mismatch_radius", group: "plant", label: "routing-radius mismatch (fraction)", paths: () => ["plant.mismatch.routing_radius"],
    get: (c) => c.plant.mismatch.routing_radius, set: (c, v) => { c.plant.mismatch.routing_radius = v; } },
];

// Every field of the form with JSON paths.
export const FIELDS = [SEED, ...PARAMS, ...EXTRA];

// The field of the form that writes the JSON path `path` of `config`, or undefined.
export function fieldOf(config, path) {
  if (path === null || path === undefined) return undefined;
  return FIELDS.find((spec) => (!spec.when || spec.when(config)) && spec.paths(config).includes(path));
}

// The range the core enforces on a field, in the form's units, at its first JSON path (or at
// `path`): {min, max} or undefined (before the catalog is loaded, or for a path with none).
export function rangeOf(spec, config, path = spec.paths(config)[0]) {
  const range = RANGES.get(path);
  if (!range) return undefined;
  const unit = spec.unit ?? 1;
  // A bound whose field sets the opposite (|θ̇|max writes -v below): its range, mirrored.
  const mirrored = path.includes("control_min");
  const [min, max] = mirrored ? [-range.max, -range.min] : [range.min, range.max];
  return { min: shown(min / unit), max: shown(max / unit) };
}

// The servo's speed limit at the output, rpm (a motor-side speed, as version-1 configurations
// give it, divided by the reduction), or null for unlimited.
function outputRpm(servo) {
  if (servo.motor_speed !== null && servo.motor_speed !== undefined) return servo.motor_speed / servo.reduction;
  return servo.output_speed ?? null;
}

// A setting as the form shows it: 12 significant digits (so 0.5° is not 0.5000000000000001).
export const shown = (v) => (v === null || v === undefined ? v : Number(v.toPrecision(12)));

// The EXTRA settings of a configuration in the form's units (undefined where it has none).
export function extrasOf(config) {
  const out = {};
  for (const spec of EXTRA) out[spec.id] = !spec.when || spec.when(config) ? shown(spec.get(config)) : undefined;
  return out;
}

// The swarm settings object of a controller config, or null for the QP (mpc).
export function swarmOf(controller) {
  if (controller.kind === "nonlinear") return controller.qpso;
  return controller.solver && controller.solver.kind !== "qp" ? controller.solver : null;
}

// The form's parameters as read from a configuration (for restoring a shared experiment).
export function paramsOf(config) {
  const swarm = swarmOf(config.controller);
  return {
    prediction: config.controller.horizon.prediction,
    control: config.controller.horizon.control,
    particles: swarm?.particles,
    iterations: swarm?.iterations,
    period: config.period,
    ...extrasOf(config),
  };
}

// Writes the form's parameters into a configuration object (in place) and returns it.
export function applyParams(config, params) {
  config.controller.horizon.prediction = params.prediction;
  config.controller.horizon.control = params.control;
  const swarm = swarmOf(config.controller);
  if (swarm) {
    swarm.particles = params.particles;
    swarm.iterations = params.iterations;
  }
  config.period = params.period;
  // A setting equal to the configuration's as shown is left alone, so its exact value stays.
  for (const spec of EXTRA) {
    const value = params[spec.id];
    if (value === undefined || (spec.when && !spec.when(config))) continue;
    if (value !== shown(spec.get(config))) spec.set(config, value);
  }
  return config;
}

// The configuration object of one controller with the form's settings.
export function buildConfig({ task, plant, seed, params }, controller) {
  const config = JSON.parse(paperConfig(task, controller, plant, BigInt(seed)));
  return applyParams(config, params);
}

// Checks one form value as the form reads it (a number, a whole number for an integer field);
// returns an error message or "". Ranges are the core's to check (`validateConfig`).
export function checkParam(spec, value) {
  if (spec.blank && value === null) return "";
  if (!Number.isFinite(value)) return "enter a number";
  // (Up to 2⁵³, the first whole number a JavaScript number may stand for more than one of.)
  if (spec.int && !(Number.isInteger(value) && value >= 0 && value <= 2 ** 53)) return "must be a whole number";
  return "";
}

// Whole-experiment checks the core would accept but a browser tab should not run.
// Returns {field, message} pairs.
export function checkWork(config) {
  const problems = [];
  const swarm = swarmOf(config.controller);
  if (swarm) {
    const perStep = swarm.particles * swarm.iterations;
    const steps = Math.floor(config.duration / config.period);
    if (perStep > MAX_WORK_PER_STEP) {
      problems.push({ field: "particles", message: `N × iterations = ${perStep} per step is over ${MAX_WORK_PER_STEP}` });
    } else if (perStep * steps > MAX_WORK_PER_RUN) {
      problems.push({ field: "iterations", message: `${steps} steps × N × iterations = ${(perStep * steps).toExponential(1)} is over ${MAX_WORK_PER_RUN.toExponential(0)}` });
    }
  }
  return problems;
}
