// The rig's health in the Rig panel: each device's state and silence, the faults since the
// last enable, the rig's start-up notes, the bus frames nobody claimed, and how the latest stop
// of the drives went. The lists are rebuilt only when what they show changes (panel.built),
// their texts updated in place at the panel's 10 Hz.
import { rig, panel, SILENT_SHOWN_S, STOP_LEVELS } from "./state.js";
import { $, fmt, setText, element } from "./dom.js";

const seconds = (s) => (s < 1 ? `${Math.round(s * 1000)} ms` : `${fmt(s, 1)} s`);
const levelName = (level) => STOP_LEVELS[level] ?? String(level);

// The devices, the faults, the start-up notes, the frame counters and the latest stop.
export function drawHealth() {
  const connected = rig.connection === "connected";
  const health = rig.health;
  const devices = Array.isArray(health?.devices) ? health.devices : [];
  const faults = Array.isArray(health?.faults) ? health.faults : [];
  const stop = rig.stopReport;
  $("rig-health").hidden = !(devices.length || stop || rig.notes.length);
  setText($("rig-devices-title"), connected ? "Devices" : "Devices (as last seen: not connected)");

  const list = $("rig-devices");
  const names = devices.map((d) => d.device).join("\n");
  if (names !== panel.built.devices) {
    panel.built.devices = names;
    list.replaceChildren(...devices.map((d) => {
      const li = element("li");
      li.dataset.device = d.device;
      li.append(element("span", "", "rig-dev-state"), " ", element("span", d.device, "rig-dev-name"), element("span", "", "rig-dev-detail"));
      return li;
    }));
  }
  devices.forEach((d, i) => {
    const li = list.children[i];
    const ok = d.ok !== false;
    if (li.dataset.ok !== String(ok)) {
      li.dataset.ok = String(ok);
      li.classList.toggle("fault", !ok);
    }
    setText(li.children[0], ok ? "ok" : "FAULT");
    const detail = [];
    if (!ok) detail.push(d.fault ?? "failed");
    if (d.silent_s === null || d.silent_s === undefined) detail.push("not heard yet");
    else if (d.silent_s > SILENT_SHOWN_S) detail.push(`silent for ${seconds(d.silent_s)}`);
    setText(li.children[2], detail.length ? ` — ${detail.join("; ")}` : "");
  });

  const faultsKey = JSON.stringify(faults);
  if (faultsKey !== panel.built.faults) {
    panel.built.faults = faultsKey;
    $("rig-faults").hidden = !faults.length;
    $("rig-faults-count").textContent = String(faults.length);
    $("rig-faults-list").replaceChildren(...faults.map((f) =>
      element("li", `${f.device} (${f.kind}) at rig time ${fmt(f.at, 2)} s: ${f.detail}`)));
  }

  const notesKey = rig.notes.join("\n");
  if (notesKey !== panel.built.notes) {
    panel.built.notes = notesKey;
    $("rig-notes").hidden = !rig.notes.length;
    $("rig-notes-count").textContent = String(rig.notes.length);
    $("rig-notes-list").replaceChildren(...rig.notes.map((n) => element("li", n)));
  }

  setText($("rig-frames"), health
    ? `frames on the rig's buses: ${health.foreign_frames ?? 0} foreign (no device's), ${health.malformed_frames ?? 0} malformed`
    : "");

  const stopKey = stop ? JSON.stringify(stop) : "";
  if (stopKey !== panel.built.stop) {
    panel.built.stop = stopKey;
    drawStopReport(stop);
  }
}

// How the latest stop of the drives went: what each was sent, and what it confirmed when.
function drawStopReport(stop) {
  const box = $("rig-stop-report");
  box.replaceChildren();
  if (!stop) {
    delete box.dataset.done;
    delete box.dataset.confirmed;
    delete box.dataset.cause;
    delete box.dataset.current;
    box.append(element("p", "none since the rig was enabled", "rig-line"));
    return;
  }
  const r = stop.report;
  const drives = Array.isArray(r.drives) ? r.drives : [];
  box.dataset.cause = r.cause;
  box.dataset.done = String(!!r.done);
  box.dataset.confirmed = String(!!r.confirmed);
  box.dataset.current = String(stop.current);
  const unconfirmed = drives.filter((d) => !d.confirmed).map((d) => d.device);
  const cause = { estop: "E-stop", fault: "Fault stop" }[r.cause] ?? `Stop (${r.cause})`;
  const when = stop.atUnixS ? ` at ${new Date(stop.atUnixS * 1000).toLocaleTimeString()}` : "";
  const outcome = r.confirmed ? "every drive confirmed"
    : `${unconfirmed.length} of ${drives.length} ${r.done ? "did not confirm" : "not confirmed yet"}: ${unconfirmed.join(", ")}`;
  box.append(element("p",
    `${cause}${when} (rig time ${fmt(r.started_at, 2)} s)${stop.current ? "" : ", before the rig was enabled again"}${r.done ? "" : ", in progress"}: ${outcome}.`,
    "rig-line"));
  const ul = element("ul", undefined, "rig-stop-drives");
  for (const d of drives) {
    const li = element("li");
    li.dataset.device = d.device;
    li.dataset.confirmed = String(!!d.confirmed);
    const sent = (d.sent ?? []).map(levelName).join(" → ") || "nothing sent";
    li.append(`${d.device}: ${sent}, `);
    if (d.confirmed) {
      li.append(`confirmed ${levelName(d.confirmed)}${Number.isFinite(d.confirmed_after_ms) ? ` after ${fmt(d.confirmed_after_ms, 1)} ms` : ""}`);
    } else {
      li.classList.add("unconfirmed");
      li.append(element("strong", r.done ? "not confirmed" : "not confirmed yet"));
    }
    ul.append(li);
  }
  box.append(ul);
  if (r.done && !r.confirmed) {
    box.append(element("p", "A drive that did not confirm its stop may still be powered: check it, and use the rig's hardware stop if it moves.", "rig-warning"));
  }
}
