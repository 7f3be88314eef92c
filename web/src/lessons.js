// The guided scenarios: each lesson is a short text and one or more experiments ("variants"),
// opened by a link `?lesson=ID` (or `?lesson=ID&variant=K`) that anyone can share. A variant
// names what the form shows (task, plant, controllers, and the parameters it changes from the
// paper's); the page sets the form from it, opens the groups of controls the lesson is about
// and folds the rest, and runs it (or, for the swarm lesson, prepares it and takes one step).
// Figures quoted here are from docs/reproduction.md (10 seeds), which scripts/sweeps.sh writes.

const ALL = ["qpso-mpc", "pso-mpc", "mpc"];

export const LESSONS = [
  {
    id: "table2",
    title: "The paper's Table 2",
    groups: [],
    text: `Chen, Qin and Li compare three controllers on four tasks: a circle, a cardioid (task 1),
      a polyline (task 2) and a spiral (task 3), eqs 30–33. The table below the view gives, per
      controller, the mean, standard deviation and largest tracking error of the tip, and the
      response time. On the simulated ideal robot the three controllers tie to three figures: with
      one free move (Md = 1), the swarms find the same optimum the exact solver does. The paper
      reports QPSO-MPC ahead of PSO-MPC ahead of MPC; the "tie" lesson shows when that ordering
      can appear. \`cdcr table\` on the command line prints all tasks over ten seeds.`,
    variants: ["circle", "cardioid", "polyline", "spiral"].map((task) => ({
      label: task, task, plant: "ideal", controllers: ALL, params: {},
    })),
  },
  {
    id: "swarm",
    title: "What the swarm does within one step",
    groups: ["group-swarm"],
    step: true,
    text: `Every sampling period the controller solves one optimisation: which change of the bend
      and turn rates minimises the predicted cost of eq 20. QPSO-MPC and PSO-MPC answer it with a
      swarm of 50 particles over 50 generations. The experiment is prepared and one step taken:
      the swarm panel shows that step's particles generation by generation. Press Step to take
      the next; compare the QPSO swarm (jumps around an attractor, eq 27) with PSO's (velocities)
      in the panel's menu. Fewer particles or generations (the Swarm group) make the swarm
      settle less well.`,
    variants: [{ label: "QPSO and PSO, one step", task: "circle", plant: "ideal", controllers: ["qpso-mpc", "pso-mpc"], params: {} }],
  },
  {
    id: "tie",
    title: "Why the exact MPC ties with the swarms, and when it does not",
    groups: ["group-params"],
    text: `With Md = 1 (one free move per step, this project's default reading of Table 1), each
      step optimises two numbers: a swarm of 50 × 50 finds the exact optimum, so QPSO-MPC, PSO-MPC
      and MPC give the same error (2.72 cm on the ideal circle, seeds 0–9). The paper's printed
      ΔW has Md + 1 entries; read so, its Md = 1 is two moves (Md = 2 here), and the exact solver
      pulls ahead: 2.00 cm against 2.16 (QPSO) and 2.21 (PSO); with Md = 5, 1.56 against 1.91.
      A small swarm (3 particles, 3 generations) falls behind even at Md = 1: QPSO 4.19 cm on
      average, with a wide spread over seeds. Neither reading gives the paper's ordering: an exact
      solver of the same QP cannot lose to a sampler of it.`,
    variants: [
      { label: "Md = 1: a tie", task: "circle", plant: "ideal", controllers: ALL, params: { control: 1 } },
      { label: "Md = 2 (the paper's printed ΔW)", task: "circle", plant: "ideal", controllers: ALL, params: { control: 2 } },
      { label: "Md = 5", task: "circle", plant: "ideal", controllers: ALL, params: { control: 5 } },
      { label: "a small swarm: 3 × 3", task: "circle", plant: "ideal", controllers: ALL, params: { particles: 3, iterations: 3 } },
    ],
  },
  {
    id: "servo",
    title: "Why the servo's speed and the estimator matter more than the optimiser",
    groups: ["group-plant"],
    text: `On the lab robot (servo lag, backlash, IMU noise and drift, a slightly wrong model) the
      error comes from the robot, not the optimiser: the controllers still agree with each other.
      The servo's speed limits how fast a cable can move. At the QDD-NU80-6's 200 rpm at the
      output (20.9 cm/s of cable) the spiral, which needs 7.9 cm/s, is tracked; at 33 rpm
      (3.5 cm/s, what this project first read from the datasheet) it cannot be, whatever the
      controller. The lab-ekf robot fuses the IMU with the encoders in a filter: compare its
      error with the plain lab robot's.`,
    variants: [
      { label: "lab spiral, 200 rpm", task: "spiral", plant: "lab", controllers: ["qpso-mpc", "mpc"], params: {} },
      { label: "lab spiral, 33 rpm", task: "spiral", plant: "lab", controllers: ["qpso-mpc", "mpc"], params: { output_speed: 33.3 } },
      { label: "lab-ekf spiral", task: "spiral", plant: "lab-ekf", controllers: ["qpso-mpc", "mpc"], params: {} },
    ],
  },
  {
    id: "weights",
    title: "The cost weights' effect (eq 20)",
    groups: ["group-weights"],
    explore: true,
    text: `The cost of eq 20 adds the predicted tracking error, weighted by B (θ and α, and the tip
      position), and the size of the control moves, weighted by C. A large C asks for gentle
      moves: the robot lags the reference and the error grows; a small C lets it chase the path.
      Explore mode is on: change a weight in the Weights group and the experiment re-runs at once.`,
    variants: [
      { label: "the paper's weights", task: "circle", plant: "ideal", controllers: ["qpso-mpc"], params: {} },
      { label: "C × 100: gentle moves", task: "circle", plant: "ideal", controllers: ["qpso-mpc"], params: { w_increment_times: 100 } },
      { label: "C ÷ 100: eager moves", task: "circle", plant: "ideal", controllers: ["qpso-mpc"], params: { w_increment_times: 0.01 } },
    ],
  },
];

// The lesson and variant a page query names (`lesson=ID`, `variant=K` counted from 0), or
// null; an unknown lesson or variant is an error with the list of what exists.
export function lessonOf(query) {
  const params = new URLSearchParams(query);
  const id = params.get("lesson");
  if (id === null) return null;
  const lesson = LESSONS.find((l) => l.id === id);
  const shown = id.length > 40 ? `${id.slice(0, 40)}…` : id;
  if (!lesson) throw new Error(`there is no lesson '${shown}' (the lessons are ${LESSONS.map((l) => l.id).join(", ")})`);
  const text = params.get("variant") ?? "0";
  const k = /^\d+$/.test(text) ? Number(text) : NaN;
  if (!(k < lesson.variants.length)) {
    throw new Error(`lesson '${id}' has variants 0 to ${lesson.variants.length - 1}, not '${text.slice(0, 20)}'`);
  }
  return { lesson, variant: lesson.variants[k], k };
}

// The shareable link of a lesson's variant (a query, relative to the page).
export const lessonLink = (lesson, k = 0) => (k ? `?lesson=${lesson.id}&variant=${k}` : `?lesson=${lesson.id}`);
