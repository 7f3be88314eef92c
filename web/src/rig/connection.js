// The Rig panel's connection to the bridge, through the link worker (rig-link.js, which holds
// the WebSocket): connecting, reconnecting with backoff, sending a command, and telling the link
// that the page is alive.
import { rig, panel, BACKOFF_MS } from "./state.js";
import { withCode } from "./address.js";
import { draw, setError } from "./render.js";

export function connect() {
  const url = withCode("/ws");
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  rig.connection = panel.attempt ? "reconnecting" : "connecting";
  rig.reconnectInMs = null;
  draw();
  panel.open = false;
  panel.link.postMessage({ type: "connect", url: url.href });
}

export function closed() {
  panel.open = false;
  const wasOperator = rig.role === "operator";
  rig.role = "viewer";
  rig.clientId = null;
  panel.pending.clear();
  if (rig.run?.status === "running") rig.run.status = "connection lost";
  if (rig.connection === "connected" && wasOperator) {
    setError("The connection to the bridge was lost: the bridge stopped the rig and released the lease.");
  }
  reconnectLater();
}

function reconnectLater() {
  const delay = BACKOFF_MS[Math.min(panel.attempt, BACKOFF_MS.length - 1)];
  panel.attempt++;
  rig.connection = "reconnecting";
  const until = performance.now() + delay;
  const tick = () => {
    rig.reconnectInMs = Math.max(0, until - performance.now());
    draw();
    if (rig.reconnectInMs <= 0) connect();
    else setTimeout(tick, Math.min(250, rig.reconnectInMs));
  };
  tick();
}

// Sends a command; returns its id (or null when not connected).
export function send(type, fields = {}) {
  if (!panel.open || rig.connection !== "connected") {
    setError(`Not connected to the bridge: ${type} was not sent.`);
    return null;
  }
  const id = panel.nextId++;
  panel.pending.set(id, { type, sentAt: performance.now() });
  panel.link.postMessage({ type: "send", message: { type, id, ...fields } });
  return id;
}

// The page is alive: the link keeps sending heartbeats (operator) or pings (viewer). Called by
// a timer and on every message received (timers are throttled in a hidden tab, messages not).
export function alive() {
  const now = performance.now();
  if (rig.role === "operator" && panel.aliveAsOperator) rig.aliveGapMaxMs = Math.max(rig.aliveGapMaxMs ?? 0, now - panel.lastAlive);
  panel.lastAlive = now;
  panel.aliveAsOperator = rig.role === "operator";
  panel.link.postMessage({ type: "alive", operator: panel.aliveAsOperator });
}

