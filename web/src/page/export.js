// The exports: a run's CSV (the worker's, or a recorded run's own text) and a plot's PNG.
import { worker } from "../boot.js";
import { page, ui, $ } from "./state.js";

export function download(name, href) {
  const a = document.createElement("a");
  a.href = href;
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
}

export async function exportCsv() {
  const controller = $("export-controller").value;
  if (controller === "recorded" && page.recorded) {
    const url = URL.createObjectURL(new Blob([page.recorded.text], { type: "text/csv" }));
    download(`cdcr-${page.recorded.label.replace(/[^\w-]+/g, "-")}.csv`, url);
    setTimeout(() => URL.revokeObjectURL(url), 1000);
    return;
  }
  const id = ++ui.csvId;
  const text = await new Promise((resolve) => { ui.csvWaiters.set(id, resolve); worker.postMessage({ type: "csv", controller, id }); });
  const url = URL.createObjectURL(new Blob([text], { type: "text/csv" }));
  download(`cdcr-${page.configs[0].task.kind}-${controller}.csv`, url);
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// The worker's answer to exportCsv.
export function csvReceived(data) {
  ui.csvWaiters.get(data.id)?.(data.text);
  ui.csvWaiters.delete(data.id);
}

// The chosen plot as a PNG.
export function exportPng() {
  const png = page.plots.png($("png-plot").value);
  if (png) download(`cdcr-${$("png-plot").value}.png`, png);
}
