// Experiment configurations: the paper's base from the core (`paperConfig`), the Table 1
// parameters from the form edited into it, and the page's own limits on what it will run.
import { paperConfig } from "../pkg/cdcr_wasm.js";

export const TASKS = ["setpoint", "circle", "cardioid", "polyline", "spiral"];
export const CONTROLLERS = ["qpso-mpc", "pso-mpc", "mpc", "qpso-nmpc"];
export const PLANTS = ["ideal", "lab", "lab-ekf"];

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
  return config;
}

// The configuration object of one controller with the form's settings.
export function buildConfig({ task, plant, seed, params }, controller) {
  const config = JSON.parse(paperConfig(task, controller, plant, BigInt(seed)));
  return applyParams(config, params);
}

// Checks one form value; returns an error message or "".
export function checkParam(spec, value) {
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
