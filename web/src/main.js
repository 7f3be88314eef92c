// The teaching page: the form, the worker that runs the experiments, the 3D replay, the plots,
// the metrics table and sharing by URL. This module starts it; its parts are in web/src/page/:
// state.js (the page's state, its colours, body[data-state] and the alert), form.js (the form),
// experiment.js (the form's experiment as the core's configurations), runs.js (the runs in the
// worker and what it answers), results.js (the metrics table and the results drawn), replay.js,
// share.js (sharing by URL), export.js (CSV and PNG), recorded.js (recorded runs replayed) and
// lessons.js; the Rig panel is web/src/rig/.
import init from "../pkg/cdcr_wasm.js";
import { CONTROLLERS, loadNames } from "./config.js";
import { RobotView } from "./scene.js";
import { Plots } from "./plots.js";
import { initRig } from "./rig/index.js";
import { SwarmView } from "./swarm.js";
import { worker, workerReady, wasmModule } from "./boot.js";
import { lessonOf } from "./lessons.js";
import { page, ui, COLORS, $, setState, showAlert } from "./page/state.js";
import { buildForm, trackTicks } from "./page/form.js";
import { experimentConfigs } from "./page/experiment.js";
import { onWorkerMessage, start, wireRuns } from "./page/runs.js";
import { wireReplay } from "./page/replay.js";
import { share, restoreFromUrl } from "./page/share.js";
import { exportCsv, exportPng } from "./page/export.js";
import { refreshRecorded, wireRecorded } from "./page/recorded.js";
import { buildLessons, openLesson, runLesson } from "./page/lessons.js";

worker.onmessage = onWorkerMessage;

// ---- start-up ------------------------------------------------------------------------------

async function main() {
  performance.mark("cdcr:main");
  await init({ module_or_path: await wasmModule });
  performance.mark("cdcr:core");
  loadNames();
  buildForm();
  page.view = new RobotView($("view"));
  performance.mark("cdcr:view");
  page.view.setRobots([COLORS[CONTROLLERS[0]]]); // the robot, straight, before any run
  page.swarm = new SwarmView($("swarm"), $("swarm-status"), $("swarm-controller"), $("swarm-zoom"),
    (controller, step, id) => worker.postMessage({ type: "swarm", controller, step, id }));
  page.plots = new Plots({ error: $("plot-error"), theta: $("plot-theta"), alpha: $("plot-alpha"), cables: $("plot-cables"), solver: $("plot-solver") });

  trackTicks();
  // Registered after the form's own listeners (buildForm's): an edit is in the form when
  // these run.
  wireRuns();
  $("share").onclick = share;
  const { view } = page;
  $("reset-view").onclick = () => view.resetView();
  $("drawing").value = view.drawing;
  $("drawing").onchange = () => { view.chosen = true; view.setDrawing($("drawing").value); };
  wireReplay();
  $("export-csv").onclick = exportCsv;
  wireRecorded();
  $("export-png").onclick = exportPng;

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
  if (restored) ui.tickOrder.splice(0, ui.tickOrder.length, ...page.sharedOrder);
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
