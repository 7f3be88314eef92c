// Recorded runs for the replay: a rig run from the bridge's run log (`GET /runs`,
// `/runs/{id}.json` for its configuration, `/runs/{id}.csv` for its samples, docs/protocol.md)
// or a CSV file dropped on the page (the bridge's, `cdcr run --csv`'s, or this page's export),
// read into the shape of the worker's results, so the 3D view, the plots and the table take
// it like a simulated run. The rig's columns are what it measured: its estimate of the state
// (`est_*`), and the simulated truth (`true_*`) only where a simulated rig logged one.

// The largest file read (a 20-minute run at 50 Hz is ~12 MB).
export const MAX_CSV_BYTES = 64 * 1024 * 1024;

// Each page column and the CSV columns it may come from, first found wins: this page's and
// `cdcr run --csv`'s names (the core's CSV_HEADER), then the bridge's (SAMPLE_COLUMNS).
const SOURCES = {
  time: ["time_s", "t_s"],
  error: ["error_cm"],
  x: ["x_cm", "est_x_cm"], y: ["y_cm", "est_y_cm"], z: ["z_cm", "est_z_cm"],
  theta: ["theta_rad", "est_theta_rad"], alpha: ["alpha_rad", "est_alpha_rad"],
  ref_x: ["ref_x_cm"], ref_y: ["ref_y_cm"], ref_z: ["ref_z_cm"],
  ref_theta: ["ref_theta_rad"], ref_alpha: ["ref_alpha_rad"],
  dl1: ["dl1_cm"], dl2: ["dl2_cm"], dl3: ["dl3_cm"], dl4: ["dl4_cm"],
  cost: ["cost"],
  solver_time_us: ["solver_time_us", "solver_us"],
};
// Columns a log must have to be replayed.
const REQUIRED = ["time", "error", "x", "y", "z", "theta", "alpha", "ref_x", "ref_y", "ref_z", "ref_theta", "ref_alpha"];

// Reads a CSV log into {columns, reference, metrics, source}: `columns` as the worker sends
// them (Float64Arrays; a column the file lacks is NaN), `reference` flat [x, y, z, θ, α] per
// sample, `source` "bridge" or "core". Throws an Error that says what is wrong, with the line.
export function parseLog(text) {
  if (text.length > MAX_CSV_BYTES) throw new Error(`the file is ${text.length} bytes, over the ${MAX_CSV_BYTES}-byte limit`);
  const lines = text.split(/\r?\n/);
  while (lines.length && lines[lines.length - 1].trim() === "") lines.pop();
  if (lines.length < 2) throw new Error("the file has no samples (a header line and at least one row are needed)");
  const header = lines[0].split(",").map((h) => h.trim());
  const index = {};
  for (const [column, names] of Object.entries(SOURCES)) {
    const at = names.map((n) => header.indexOf(n)).find((i) => i >= 0);
    if (at !== undefined) index[column] = at;
  }
  const missing = REQUIRED.filter((c) => index[c] === undefined);
  if (missing.length) {
    throw new Error(`not a cdcr log: no ${missing.map((c) => SOURCES[c].join(" or ")).slice(0, 3).join(", ")}`
      + `${missing.length > 3 ? ` (and ${missing.length - 3} more)` : ""} column in the header`);
  }
  const n = lines.length - 1;
  const columns = Object.fromEntries(Object.keys(SOURCES).map((c) => [c, new Float64Array(n).fill(NaN)]));
  for (let row = 0; row < n; row++) {
    const cells = lines[row + 1].split(",");
    if (cells.length !== header.length) {
      throw new Error(`line ${row + 2} has ${cells.length} values, the header ${header.length}`);
    }
    for (const [column, at] of Object.entries(index)) {
      const cell = cells[at].trim();
      // The bridge leaves `true_*` and the optional columns empty where it has none.
      if (cell === "") {
        if (REQUIRED.includes(column)) throw new Error(`line ${row + 2}: ${header[at]} is empty`);
        continue;
      }
      const value = Number(cell);
      if (!Number.isFinite(value)) throw new Error(`line ${row + 2}: ${header[at]} is '${cell.slice(0, 20)}', not a number`);
      columns[column][row] = value;
    }
  }
  for (let row = 1; row < n; row++) {
    if (!(columns.time[row] > columns.time[row - 1])) throw new Error(`line ${row + 2}: the time does not increase`);
  }
  const reference = new Float64Array(5 * n);
  for (let k = 0; k < n; k++) {
    reference.set([columns.ref_x[k], columns.ref_y[k], columns.ref_z[k], columns.ref_theta[k], columns.ref_alpha[k]], 5 * k);
  }
  return { columns, reference, metrics: metricsOf(columns), source: header.includes("t_s") ? "bridge" : "core" };
}

// The table's metrics of a recorded log: mean, standard deviation and largest tracking error
// and the median solver time (the response time needs the run's task, so it is left out).
function metricsOf(columns) {
  const e = Array.from(columns.error);
  const mean = e.reduce((a, b) => a + b, 0) / e.length;
  const std = Math.sqrt(e.reduce((a, b) => a + (b - mean) ** 2, 0) / e.length);
  const solver = Array.from(columns.solver_time_us).filter(Number.isFinite).sort((a, b) => a - b);
  return {
    mean_error_cm: mean,
    std_error_cm: std,
    max_error_cm: Math.max(...e),
    response_time_s: null,
    solver_time_median_us: solver.length ? solver[Math.floor(solver.length / 2)] : null,
  };
}

// The sampling period of a log, s: the median time step.
export function periodOf(columns) {
  const steps = [];
  for (let k = 1; k < columns.time.length; k++) steps.push(columns.time[k] - columns.time[k - 1]);
  steps.sort((a, b) => a - b);
  return steps.length ? steps[Math.floor(steps.length / 2)] : 0.02;
}

// The bridge's recorded runs, newest first, or null when the page is not served by a bridge
// (or the bridge refuses): `url(path)` adds what the bridge asks of viewers (a class code).
export async function listRuns(url) {
  try {
    // Only a bridge has a run log (a static server would answer 404).
    const page = await fetch(location.href, { method: "HEAD", cache: "no-store" });
    if (!page.headers.get("x-cdcr-bridge")) return null;
    const response = await fetch(url("/runs"), { cache: "no-store" });
    if (!response.ok || !response.headers.get("x-cdcr-bridge")) return null;
    const runs = await response.json();
    return Array.isArray(runs) ? runs.filter((r) => r.samples > 0).sort((a, b) => b.id - a.id) : null;
  } catch {
    return null;
  }
}

// Rig run `id` from the bridge: {detail (summary and configuration), log, text}.
export async function fetchRun(url, id) {
  const get = async (path, how) => {
    const response = await fetch(url(path), { cache: "no-store" });
    if (!response.ok) throw new Error(`${path}: ${response.status} ${(await response.text()).slice(0, 200)}`);
    return how(response);
  };
  const [detail, text] = await Promise.all([get(`/runs/${id}.json`, (r) => r.json()), get(`/runs/${id}.csv`, (r) => r.text())]);
  return { detail, log: parseLog(text), text };
}
