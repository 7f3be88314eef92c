// The Rig panel: the page connected to a cdcr-bridge (docs/protocol.md). Shown only when the
// page is served by a bridge (its responses carry the `x-cdcr-bridge` header); from a static
// host the panel stays hidden. It shows the connection and its round-trip time, takes and
// releases the operator lease with the token, runs the page's current experiment on the rig
// while the browser simulates the same configuration in its own worker (prediction against
// measurement: a second robot in the 3D view and a plot), stops, e-stops (the button or
// Escape, for anyone) and resets the e-stop; it reconnects by itself with backoff. Below, what
// the rig's devices are doing: each device's state and silence, why the e-stop is latched, how
// the latest stop of the drives went (what each drive was sent, whether it confirmed), the
// rig's start-up notes and the bus frames nobody claimed. And, once connected, the E-STOP bar
// fixed to the bottom of the viewport (#rig-bar in index.html): the same E-STOP, the rig's mode,
// who is operator and a banner when the e-stop is latched, a device or the rig is at fault, or
// the connection is lost; wherever the visitor scrolls.
//
// State for the tests: window.cdcrRig. This module starts the panel; its parts, beside it in
// web/src/rig/: state.js (the panel's state and fixed numbers), address.js (the token and the
// class code taken from the address), connection.js (the link, rig-link.js, and sending),
// messages.js (what the bridge sends), prediction.js (the browser's simulation of the rig's
// run), controls.js (the markup and its buttons), render.js and health.js (the drawing) and
// dom.js (helpers).
import { addPanelRobot } from "../scene.js";
import { rig, panel, PROTOCOL_VERSION, RIG_COLOR, PREDICTED_COLOR, ALIVE_MS } from "./state.js";
import { connect, closed, alive } from "./connection.js";
import { receive } from "./messages.js";
import { build, estop } from "./controls.js";
import { $ } from "./dom.js";
import { queueDraw, setError } from "./render.js";

export { withCode } from "./address.js";

// ---- start-up ----------------------------------------------------------------------------

// Shows the panel if the page is served by a bridge. `experiment()` returns the page's current
// experiment configuration object (or null, its problems shown by the page).
export async function initRig({ view, experiment }) {
  const section = $("rig");
  if (!section) return;
  panel.options = { view, experiment };
  const version = await bridgeVersion();
  section.dataset.bridge = version === null ? "none" : String(version);
  if (version === null) return; // a static host: no panel
  build(section);
  if (version !== String(PROTOCOL_VERSION)) {
    setError(`This bridge speaks protocol ${version}; this page speaks ${PROTOCOL_VERSION}. Reload the page from the bridge.`);
    return;
  }
  panel.robots = { rig: addPanelRobot(view, RIG_COLOR, false), predicted: addPanelRobot(view, PREDICTED_COLOR, true) };
  document.addEventListener("keydown", (e) => { if (e.key === "Escape") estop(); });
  // Beside this module, and beside dist/page.js once bundled (web/build.mjs).
  panel.link = new Worker(new URL("./rig-link.js", import.meta.url), { type: "module" });
  panel.link.onmessage = ({ data }) => {
    if (data.type === "open") panel.open = true;
    else if (data.type === "message") receive(data.message);
    else if (data.type === "rtt") { rig.rttMs = data.ms; queueDraw(); }
    else if (data.type === "closed") closed();
  };
  setInterval(alive, ALIVE_MS);
  connect();
}

// The bridge's protocol version from the page's own response headers, or null.
async function bridgeVersion() {
  if (!location.protocol.startsWith("http")) return null;
  try {
    const response = await fetch(location.href, { method: "HEAD", cache: "no-store" });
    return response.headers.get("x-cdcr-bridge");
  } catch {
    return null;
  }
}
