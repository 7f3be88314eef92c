// Experiment configurations: the paper's base from the core (`paperConfig`), the Table 1
// parameters from the form edited into it, and the page's own limits on what it will run.
import { paperConfig, taskNames, controllerNames, plantPresets } from "../pkg/cdcr_wasm.js";

// The tasks, controllers and plant presets the core knows, filled from the core by `loadNames`
// once the WebAssembly is initialised (so no list is kept here as well).
export const TASKS = [];
export const CONTROLLERS = [];
export const PLANTS = [];

export function loadNames() {
  TASKS.splice(0, TASKS.length, ...taskNames());
  CONTROLLERS.splice(0, CONTROLLERS.length, ...controllerNames());
  PLANTS.splice(0, PLANTS.length, ...plantPresets());
}

// Per-step and per-run swarm work the page refuses (evaluations of the cost).
export const MAX_WORK_PER_STEP = 1e5;
export const MAX_WORK_PER_RUN = 2e8;

// The Table 1 fields of the form: id, label, integer?, range.
export const PARAMS = [
  { id: "prediction", label: "prediction horizon Mq", int: true, min: 1, max: 200 },
  { id: "control", label: "control horizon Md", int: true, min: 1, max: 50 },
  { id: "particles", label: "particles N", int: true, min: 2, max: 2000 },
  { id: "iterations", label: "iterations", int: true, min: 1, max: 2000 },
  { id: "period", label: "sampling period T (s)", int: false, min: 1e-3, max: 0.5 },
];

const DEG = Math.PI / 180;
const sym = (a, i, v) => { a.control_min[i] = -v; a.control_max[i] = v; };

// The other editable settings: where each lives in the configuration (get/set, in the form's
// units), its range, the name the core's validation uses for it, and its fieldset. `when`
// says whether a controller configuration has the setting; `blank` lets it be empty (null),
// shown with `placeholder`; `keep` leaves a plant field alone when the plant preset changes.
export const EXTRA = [
  { id: "swarm_seed", group: "swarm", label: "swarm seed (blank = the seed)", min: 0, max: 2 ** 53 - 1, int: true, blank: true, core: "swarm_seed", placeholder: "the seed",
    get: (c) => c.swarm_seed ?? null, set: (c, v) => { c.swarm_seed = v; } },
  { id: "eta_start", group: "swarm", label: "QPSO η start", min: 1e-6, max: 2, core: "qpso.eta_start",
    when: (c) => swarmOf(c.controller)?.eta_start !== undefined,
    get: (c) => swarmOf(c.controller).eta_start, set: (c, v) => { swarmOf(c.controller).eta_start = v; } },
  { id: "eta_end", group: "swarm", label: "QPSO η end", min: 1e-6, max: 2, core: "qpso.eta_end",
    when: (c) => swarmOf(c.controller)?.eta_end !== undefined,
    get: (c) => swarmOf(c.controller).eta_end, set: (c, v) => { swarmOf(c.controller).eta_end = v; } },
  { id: "w_angle", group: "weights", label: "B: θ and α weight", min: 0, max: 1e6,
    get: (c) => c.controller.weights.state[3], set: (c, v) => { c.controller.weights.state.splice(3, 2, v, v); } },
  { id: "w_position", group: "weights", label: "B: position weight", min: 0, max: 1e6,
    get: (c) => c.controller.weights.state[0], set: (c, v) => { c.controller.weights.state.splice(0, 3, v, v, v); } },
  { id: "w_increment", group: "weights", label: "C: increment weight", min: 0, max: 1e6, core: "weights.increment",
    get: (c) => c.controller.weights.increment[0], set: (c, v) => { c.controller.weights.increment = [v, v]; } },
  { id: "w_slack", group: "weights", label: "ρ: slack weight", min: 0, max: 1e9, core: "weights.slack",
    get: (c) => c.controller.weights.slack, set: (c, v) => { c.controller.weights.slack = v; } },
  { id: "cable_speed_max", group: "bounds", label: "cable speed max (cm/s, blank = none)", min: 1e-3, max: 1e4, blank: true, core: "cable_speed_max", placeholder: "none",
    get: (c) => c.controller.bounds.cable_speed_max ?? null, set: (c, v) => { c.controller.bounds.cable_speed_max = v; } },
  { id: "theta_dot_max", group: "bounds", label: "|θ̇|max (rad/s)", min: 1e-3, max: 100,
    get: (c) => c.controller.bounds.control_max[0], set: (c, v) => sym(c.controller.bounds, 0, v) },
  { id: "alpha_dot_max", group: "bounds", label: "|α̇|max (rad/s)", min: 1e-3, max: 100,
    get: (c) => c.controller.bounds.control_max[1], set: (c, v) => sym(c.controller.bounds, 1, v) },
  { id: "increment_max", group: "bounds", label: "|Δw|max (rad/s)", min: 1e-3, max: 100, core: "increment_max",
    get: (c) => c.controller.bounds.increment_max[0], set: (c, v) => { c.controller.bounds.increment_max = [v, v]; } },
  { id: "theta_max", group: "bounds", label: "θ max (rad)", min: 1e-3, max: 2 * Math.PI, core: "state_max",
    get: (c) => c.controller.bounds.state_max[3], set: (c, v) => { c.controller.bounds.state_max[3] = v; } },
  { id: "output_speed", group: "plant", label: "servo speed at the output (rpm, blank = unlimited)", min: 1e-3, max: 1e5, blank: true, core: "servo.output_speed",
    get: (c) => outputRpm(c.plant.servo), set: (c, v) => { c.plant.servo.output_speed = v; c.plant.servo.motor_speed = null; } },
  { id: "plant_seed", group: "plant", label: "plant seed: noise and drift (blank = the seed)", min: 0, max: 2 ** 53 - 1, int: true, blank: true, core: "plant_seed", placeholder: "the seed", keep: true,
    get: (c) => c.plant_seed ?? null, set: (c, v) => { c.plant_seed = v; } },
  { id: "time_constant", group: "plant", label: "servo time constant (s)", min: 0, max: 10, core: "servo.time_constant",
    get: (c) => c.plant.servo.time_constant, set: (c, v) => { c.plant.servo.time_constant = v; } },
  { id: "backlash", group: "plant", label: "cable backlash (cm)", min: 0, max: 5, core: "cable.backlash",
    get: (c) => c.plant.cable.backlash, set: (c, v) => { c.plant.cable.backlash = v; } },
  { id: "orientation_noise", group: "plant", label: "IMU orientation noise (°)", min: 0, max: 0.5 / DEG, core: "imu.orientation_noise",
    get: (c) => c.plant.imu.orientation_noise / DEG, set: (c, v) => { c.plant.imu.orientation_noise = v * DEG; } },
  { id: "mismatch_length", group: "plant", label: "length mismatch (fraction)", min: -0.5, max: 0.5, core: "mismatch.length",
    get: (c) => c.plant.mismatch.length, set: (c, v) => { c.plant.mismatch.length = v; } },
  { id: "mismatch_radius", group: "plant", label: "routing-radius mismatch (fraction)", min: -0.5, max: 0.5, core: "mismatch.routing_radius",
    get: (c) => c.plant.mismatch.routing_radius, set: (c, v) => { c.plant.mismatch.routing_radius = v; } },
];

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

// Checks one form value; returns an error message or "".
export function checkParam(spec, value) {
  if (spec.blank && value === null) return "";
  if (!Number.isFinite(value)) return "enter a number";
  if (spec.int && !Number.isInteger(value)) return "must be a whole number";
  if (value < spec.min || value > spec.max) return `between ${spec.min} and ${spec.max}`;
  return "";
}

// Whole-experiment checks the core would accept but a browser tab should not run.
// Returns {field, message} pairs.
export function checkWork(config) {
  const problems = [];
  const { horizon } = config.controller;
  if (horizon.control > horizon.prediction) {
    problems.push({ field: "control", message: "Md cannot exceed Mq" });
  }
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
