// The results of a run: the metrics table (as the command line prints it), the plots, the 3D
// view's traces, the replay's range, the export's controllers and the swarm of the step shown.
import { page, ui, COLORS, $ } from "./state.js";
import { startReplay } from "./replay.js";

const METRICS = ["mean_error_cm", "std_error_cm", "max_error_cm", "response_time_s", "solver_time_median_us"];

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

export function showResults() {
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
  page.plots.draw(page.runs, colors);
  page.view.setReference(page.runs[0].reference);
  page.view.setTraces(page.runs, colors);
  const steps = Math.max(...page.runs.map((r) => r.columns.time.length));
  $("replay-pos").max = String(Math.max(0, steps - 1));
  $("replay-pos").value = String(Math.max(0, steps - 1));
  page.view.showStep(page.runs, steps - 1);
  $("export-controller").replaceChildren(...page.runs.map((r) => new Option(r.controller, r.controller)));
  if (page.state === "running" && !page.exploring) startReplay();
  // The swarm of the step shown: the replay's first, or (paused) the last step taken.
  // (In explore mode the first step's: the last would have the worker run the whole
  // experiment again before it can take the next edit.)
  page.swarm.follow(page.exploring ? 0 : ui.replay ? ui.replay.from : steps - 1, page.state !== "running");
}
