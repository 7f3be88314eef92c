// The replay at 60 frames a second: the runs' logged samples shown in the 3D view (between
// samples too) and the swarm, at the chosen speed, from the replay bar's position.
import { page, ui, $ } from "./state.js";

export function startReplay() {
  if (!page.runs.length) return;
  const last = Number($("replay-pos").max);
  ui.replay = { start: performance.now(), from: Number($("replay-pos").value) >= last ? 0 : Number($("replay-pos").value) };
  $("replay").textContent = "Stop";
  requestAnimationFrame(replayFrame);
}

export function stopReplay() {
  ui.replay = null;
  $("replay").textContent = "Replay";
}

function replayFrame(now) {
  if (!ui.replay || !page.runs.length) return;
  const period = page.configs[0].period;
  const speed = Number($("replay-speed").value);
  const last = Number($("replay-pos").max);
  // A fractional step: the 3D view moves smoothly between the logged samples.
  const k = Math.min(ui.replay.from + Math.max(0, now - ui.replay.start) / 1000 * speed / period, last);
  const step = Math.floor(k);
  if ($("replay-pos").valueAsNumber !== step) $("replay-pos").value = String(step);
  page.view.showStep(page.runs, k);
  page.swarm.follow(step);
  if (k >= last) stopReplay();
  else requestAnimationFrame(replayFrame);
}

// The replay bar: Replay (Stop while playing) and its position.
export function wireReplay() {
  $("replay").onclick = () => (ui.replay ? stopReplay() : startReplay());
  $("replay-pos").oninput = () => {
    stopReplay();
    page.view.showStep(page.runs, Number($("replay-pos").value));
    page.swarm.follow(Number($("replay-pos").value), true);
  };
}
