// The Rig panel's connection to the bridge, in a dedicated worker so that the operator's
// heartbeats (every 100 ms, the bridge's timeout is 300 ms) do not wait for the page's main
// thread, which the 3D view and the plots can hold for a few hundred ms. The page proves it is
// alive by posting "alive" (on a timer and on every message); the worker sends heartbeats only
// while the page has done so within ALIVE_MS, so a page frozen longer still stops the rig.
// Messages in:  {type: "connect", url} | {type: "send", message} | {type: "alive", operator}
// Messages out: {type: "open"} | {type: "message", message} | {type: "closed"} |
//               {type: "rtt", ms} (a heartbeat's round trip)
const HEARTBEAT_MS = 100;
const PING_MS = 1000; // a viewer's heartbeat, only for the round trip
const ALIVE_MS = 1000;
const HEARTBEAT_IDS = 2 ** 40; // heartbeat ids from here, apart from the page's command ids

let ws = null;
let operator = false;
let lastAlive = 0;
let lastSent = 0;
let nextHeartbeat = HEARTBEAT_IDS;
const heartbeats = new Map(); // id → sent at

function send(message) {
  if (!ws || ws.readyState !== WebSocket.OPEN) return false;
  ws.send(JSON.stringify(message));
  lastSent = performance.now();
  return true;
}

setInterval(() => {
  const now = performance.now();
  if (!ws || ws.readyState !== WebSocket.OPEN || now - lastAlive > ALIVE_MS) return;
  if (now - lastSent < (operator ? HEARTBEAT_MS - 10 : PING_MS)) return;
  const id = nextHeartbeat++;
  heartbeats.set(id, now);
  if (heartbeats.size > 100) heartbeats.delete(heartbeats.keys().next().value);
  send({ type: "heartbeat", id });
}, 20);

onmessage = ({ data }) => {
  switch (data.type) {
    case "connect": {
      ws?.close();
      heartbeats.clear();
      const socket = new WebSocket(data.url);
      ws = socket;
      socket.onopen = () => postMessage({ type: "open" });
      socket.onmessage = (e) => {
        let message;
        try { message = JSON.parse(e.data); } catch { return; }
        if (message.type === "ack" && heartbeats.has(message.id)) {
          postMessage({ type: "rtt", ms: performance.now() - heartbeats.get(message.id) });
          heartbeats.delete(message.id);
          return;
        }
        postMessage({ type: "message", message });
      };
      socket.onclose = () => {
        if (ws !== socket) return;
        ws = null;
        postMessage({ type: "closed" });
      };
      break;
    }
    case "send":
      send(data.message);
      break;
    case "alive":
      lastAlive = performance.now();
      operator = data.operator;
      break;
    case "close":
      ws?.close();
      ws = null;
      break;
  }
};
