// The Rig panel's markup and its controls: the lease (the operator token, Take control,
// Release), Run on rig (the page's experiment, which the browser predicts meanwhile), Stop,
// Jog, Commission, Reset e-stop, and E-STOP, the panel's and the E-STOP bar's (#rig-bar in
// index.html; Escape too, index.js). Each sends its command (connection.js); what the bridge
// answers comes back through messages.js.
import { rig, panel, RIG_COLOR, PREDICTED_COLOR, HEARTBEAT_MS } from "./state.js";
import { urlToken } from "./address.js";
import { send } from "./connection.js";
import { $ } from "./dom.js";
import { draw, setError } from "./render.js";

export function build(section) {
  section.hidden = false;
  section.innerHTML = `
    <h2 id="rig-title">Rig</h2>
    <div class="rig-grid">
      <div>
        <p class="rig-line"><output id="rig-connection" role="status">connecting…</output>
          <span id="rig-latency"></span></p>
        <p class="rig-line" id="rig-who"></p>
        <div class="buttons">
          <label>operator token <input id="rig-token" type="password" autocomplete="off" spellcheck="false"></label>
          <button id="rig-take" type="button">Take control</button>
          <button id="rig-release" type="button">Release</button>
        </div>
        <div class="buttons">
          <button id="rig-run" type="button">Run on rig</button>
          <button id="rig-stop" type="button">Stop</button>
          <button id="rig-reset" type="button">Reset e-stop</button>
        </div>
        <div class="buttons">
          <label>θ (rad) <input id="rig-jog-theta" type="number" step="0.05" min="0" value="0.5"></label>
          <label>α (rad) <input id="rig-jog-alpha" type="number" step="0.1" value="0"></label>
          <button id="rig-jog" type="button" title="Move to this bend at bounded rates">Jog</button>
        </div>
        <div class="buttons">
          <button id="rig-commission" type="button" title="Tension the cables pair by pair, find the spool zeros at the straight pose, check the IMU's tilt">Commission</button>
          <progress id="rig-commission-progress" max="1" value="0" aria-label="commissioning" hidden></progress>
        </div>
        <p class="rig-line" id="rig-commission-state" role="status" aria-live="polite" hidden></p>
        <div id="rig-error" role="alert" hidden></div>
      </div>
      <div>
        <button id="rig-estop" type="button" class="rig-estop" title="Escape also e-stops">E-STOP <small>(Esc)</small></button>
        <p class="rig-line" id="rig-estop-state"></p>
        <p class="rig-line" id="rig-estop-reason" hidden></p>
      </div>
      <div>
        <p class="rig-line" id="rig-status"></p>
        <p class="rig-line legend-inline"><span><i style="background:${RIG_COLOR}"></i>rig (measured)</span>
          <span><i style="background:${PREDICTED_COLOR}"></i>browser prediction</span></p>
      </div>
    </div>
    <div class="rig-health" id="rig-health" hidden>
      <div>
        <h3 id="rig-devices-title">Devices</h3>
        <ul id="rig-devices" class="rig-devices" aria-labelledby="rig-devices-title"></ul>
        <details id="rig-faults" hidden><summary>faults since the last enable (<span id="rig-faults-count">0</span>)</summary>
          <ol id="rig-faults-list"></ol></details>
        <details id="rig-notes" hidden><summary>start-up notes (<span id="rig-notes-count">0</span>)</summary>
          <ul id="rig-notes-list"></ul></details>
        <p class="rig-small" id="rig-frames"></p>
      </div>
      <div>
        <h3 id="rig-stop-title">Latest stop of the drives</h3>
        <div id="rig-stop-report" aria-labelledby="rig-stop-title"></div>
      </div>
    </div>
    <div id="rig-plot"></div>
    <aside class="explain">
      <h3>Prediction against measurement</h3>
      <p>Run on rig sends the experiment above to the bridge; at the same time the browser simulates
      the same configuration (its simulated robot included), so the rig's robot (orange) and the
      browser's (pale teal) can be compared step by step. Jog moves the rig to a bend θ in the
      plane α at bounded rates (the bridge refuses targets beyond the rig's limits). The bridge checks every command against the
      rig's limits; the operator's page sends a heartbeat every ${HEARTBEAT_MS} ms, and the rig stops by
      itself when they stop (the page closed, frozen for a second or cut off). Anyone may e-stop; only the operator resets it.</p>
      <p>The bridge watches every device: a servo that falls silent, raises an alarm or leaves its
      state (or an IMU the estimator relies on that falls silent or reports an error) stops every
      drive and latches the e-stop. Each drive is sent a stop; one that
      does not confirm it in time is sent the next stronger one (quick stop, then disable, then a
      CAN NMT stop). The e-stop cannot be reset while a device is still failing.</p>
    </aside>`;
  $("rig-token").value = urlToken;
  $("rig-take").onclick = () => {
    const token = $("rig-token").value.trim();
    send("acquire_lease", token ? { token } : {});
  };
  $("rig-release").onclick = () => send("release_lease");
  $("rig-run").onclick = runOnRig;
  $("rig-stop").onclick = () => send("stop");
  $("rig-jog").onclick = () => {
    const theta = Number($("rig-jog-theta").value), alpha = Number($("rig-jog-alpha").value);
    // The bridge checks the target against the rig's limits and answers with the reason.
    if (!Number.isFinite(theta) || !Number.isFinite(alpha)) setError("Jog: θ and α must be numbers.");
    else send("jog", { theta, alpha });
  };
  $("rig-reset").onclick = () => send("reset_estop");
  $("rig-commission").onclick = () => send("commission");
  $("rig-estop").onclick = estop;
  buildBar();
  draw();
}

// The E-STOP bar: its button is the panel's E-STOP. The page keeps its end clear of the bar:
// --rig-bar-height (style.css) pads the body and the scroll-into-view margin.
function buildBar() {
  const bar = $("rig-bar");
  if (!bar) return;
  $("rig-bar-estop").onclick = estop;
  const pad = () => document.documentElement.style.setProperty("--rig-bar-height", `${bar.offsetHeight}px`);
  if (typeof ResizeObserver === "function") new ResizeObserver(pad).observe(bar);
  bar.pad = pad;
}

export function estop() {
  const id = send("estop");
  if (id !== null) rig.estopSentAt = performance.now();
  else setError("Not connected to the bridge: the e-stop could not be sent. Use the rig's hardware stop.");
}

function runOnRig() {
  const config = panel.options.experiment();
  if (!config) { setError("The experiment above has problems (see the form): nothing was sent."); return; }
  setError("");
  rig.sentConfig = config;
  send("start_experiment", { config });
}
