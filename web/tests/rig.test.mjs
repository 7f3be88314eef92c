// End to end: the page's Rig panel against a real cdcr-bridge (`--rig sim`) in headless
// Chromium. Builds nothing: expects the bridge at $CDCR_BRIDGE_BIN (default
// target/release/cdcr-bridge; skipped when that default is missing and the variable is unset)
// and web/pkg/ and web/node_modules/ built, as scripts/test-web.sh does. The device-fault test
// also needs the simulated rig daemon at $CDCR_SOCKETCAND_BIN (default
// target/release/cdcr-socketcand, skipped the same way): the bridge drives its CiA 402 drives
// over socketcand, and the test silences one of them through the daemon's stdin.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { spawn } from "node:child_process";
import { existsSync, mkdtempSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { launchChromium } from "./chromium.mjs";
import { repo, skip, TOKEN, startBridge as startBridgeAt, killBridge as killBridgeOf } from "./bridge.mjs";
import { serve } from "./serve.mjs";

const daemonBin = process.env.CDCR_SOCKETCAND_BIN ?? join(repo, "target/release/cdcr-socketcand");
const skipDaemon = skip || (!process.env.CDCR_SOCKETCAND_BIN && !existsSync(daemonBin)
  ? `no cdcr-socketcand at ${daemonBin} (build it, or set CDCR_SOCKETCAND_BIN)` : false);

let browser, bridge, page, context, dir;

// How long a page may take to show what the bridge sent: typically 100–200 ms here, but the two
// cores are shared by Chromium's processes, the bridge and the simulated rig, and under load a
// draw can wait seconds. (How fast the rig itself stops is bridge/tests/faults.rs's measure.)
const SHOWN_MS = 5_000;

// The bridge on `bind` (on `rig`, with a run log in the test's directory); web/tests/bridge.mjs.
const startBridge = (bind, rig = ["--rig", "sim"], db = join(dir, "runs.sqlite")) => startBridgeAt(bind, rig, db);
const killBridge = (which = bridge) => killBridgeOf(which);

before(async () => {
  if (skip) return;
  dir = mkdtempSync(join(tmpdir(), "cdcr-rig-test-"));
  bridge = await startBridge("127.0.0.1:0");
  browser = await launchChromium();
});

after(async () => {
  await context?.close();
  await browser?.close();
  if (bridge) await killBridge();
  if (dir) rmSync(dir, { recursive: true, force: true });
});

const rigState = () => page.evaluate(() => {
  const r = window.cdcrRig;
  return {
    connection: r.connection, role: r.role, estop: r.estop, mode: r.mode, tip: r.tip,
    run: r.run && { id: r.run.id, k: r.run.k, points: r.run.points, predicted: !!r.run.predicted },
    // Why the e-stop latched, and the errors shown: for a failure's message.
    why: document.getElementById("rig-estop-reason")?.textContent,
    errors: r.errors?.slice(-3).map((e) => e.message),
  };
});

// What a separate client sees on the bridge: the hello and the next telemetry.
async function bridgeView() {
  const other = await context.newPage();
  await other.goto(`${bridge.url}runs`);
  const seen = await other.evaluate(() => new Promise((resolve, reject) => {
    const ws = new WebSocket(`ws://${location.host}/ws`);
    let hello = null;
    ws.onmessage = (e) => {
      const m = JSON.parse(e.data);
      if (m.type === "hello") hello = m;
      if (m.type === "telemetry" && hello) { ws.close(); resolve({ hello_estop: hello.estop_latched, estop: m.estop_latched, mode: m.mode }); }
    };
    ws.onerror = () => reject(new Error("websocket error"));
  }));
  await other.close();
  return seen;
}

test("from a static host the Rig panel stays hidden", { skip }, async () => {
  const server = await serve();
  const ctx = await browser.newContext();
  const p = await ctx.newPage();
  await p.goto(server.url);
  await p.waitForFunction(() => document.getElementById("rig").dataset.bridge !== undefined, null, { timeout: 30_000 });
  assert.equal(await p.locator("#rig").isHidden(), true);
  assert.equal(await p.evaluate(() => document.getElementById("rig").dataset.bridge), "none");
  // Nor the E-STOP bar, wherever the page is scrolled: there is no rig to stop.
  await p.evaluate(() => window.scrollTo(0, document.body.scrollHeight));
  assert.equal(await p.locator("#rig-bar").isHidden(), true);
  await ctx.close();
  await server.close();
});

test("served by the bridge, the panel connects and shows the round trip", { skip }, async () => {
  const head = await fetch(bridge.url, { method: "HEAD" });
  assert.equal(head.headers.get("x-cdcr-bridge"), "1");
  context = await browser.newContext({ viewport: { width: 1400, height: 1300 } });
  page = await context.newPage();
  page.on("pageerror", (e) => console.error("page error:", e));
  await page.goto(bridge.url);
  await page.waitForFunction(() => document.body.dataset.state === "idle", null, { timeout: 30_000 });
  await page.waitForFunction(() => document.getElementById("rig").dataset.connection === "connected", null, { timeout: 15_000 });
  assert.equal(await page.locator("#rig").isVisible(), true);
  await page.waitForFunction(() => /round trip \d+\.\d ms/.test(document.getElementById("rig-latency").textContent), null, { timeout: 5_000 });
  assert.match(await page.locator("#rig-connection").textContent(), /connected/);
  assert.match(await page.locator("#rig-who").textContent(), /viewer/);
  // The rig's robot is drawn from telemetry.
  await page.waitForFunction(() => window.cdcrRig.tip !== null, null, { timeout: 5_000 });
  // Its devices (four SCA actuators and the MTi), all ok, and the start-up notes (SCA
  // actuators have no communication watchdog).
  await page.waitForFunction(() => document.querySelectorAll("#rig-devices li").length === 5, null, { timeout: 5_000 });
  const devices = await page.locator("#rig-devices li").evaluateAll((items) => items.map((li) => [li.dataset.device, li.dataset.ok]));
  assert.deepEqual(devices.map(([, ok]) => ok), ["true", "true", "true", "true", "true"]);
  assert.equal(devices[4][0], "MTi");
  assert.equal(await page.locator("#rig-notes").isHidden(), false);
  assert.match(await page.locator("#rig-notes-list").textContent(), /SCA: the protocol has no communication watchdog/);
  assert.match(await page.locator("#rig-frames").textContent(), /\d+ foreign .*\d+ malformed/);
});

test("a viewer cannot run: the bridge's refusal is shown", { skip }, async () => {
  await page.click("#rig-run");
  await page.waitForFunction(() => !document.getElementById("rig-error").hidden, null, { timeout: 5_000 });
  assert.match(await page.locator("#rig-error").textContent(), /start_experiment refused \(not_operator\)/);
  assert.equal((await rigState()).mode, "idle");
});

test("a wrong token is refused", { skip }, async () => {
  await page.fill("#rig-token", "not-the-token");
  await page.click("#rig-take");
  await page.waitForFunction(() => /bad_token/.test(document.getElementById("rig-error").textContent), null, { timeout: 5_000 });
  assert.equal((await rigState()).role, "viewer");
});

// A second page on the bridge, once its panel is connected.
async function panelPage() {
  const other = await context.newPage();
  await other.goto(bridge.url);
  await other.waitForFunction(() => window.cdcrRig?.connection === "connected", null, { timeout: 15_000 });
  // And the page up (its core compiled, the form built): what it does while starting competes
  // for the machine's two cores with the pages it is tested against.
  await other.waitForFunction(() => document.body.dataset.state === "idle", null, { timeout: 30_000 });
  return other;
}

// A test that latched the e-stop and failed before resetting it leaves the rig refusing
// everything: the tests after it start from a clear e-stop whatever came before.
async function clearEstop() {
  if (!(await page.evaluate(() => window.cdcrRig.estop))) return;
  await page.click("#rig-reset");
  await page.waitForFunction(() => document.getElementById("rig").dataset.estop === "false", null, { timeout: 5_000 });
}

// Waits until `p`'s plot of the run has measured and predicted points.
const bothPlotted = (p, measured) => p.waitForFunction((measured) => {
  const points = window.cdcrRig.run?.points;
  return points && points.measured >= measured && points.predicted > 10;
}, measured, { timeout: 30_000 });

test("with the token: take control, run on the rig, measured against predicted", { skip }, async () => {
  await page.fill("#rig-token", TOKEN);
  await page.click("#rig-take");
  await page.waitForFunction(() => document.getElementById("rig").dataset.role === "operator", null, { timeout: 5_000 });
  assert.equal(await page.locator("#rig-error").isHidden(), true);
  // The heartbeats keep the lease (the bridge's timeout is 300 ms).
  await page.waitForTimeout(1000);
  assert.equal((await rigState()).role, "operator");

  const viewer = await panelPage(); // watching before the run starts
  // What the page sends, byte for byte: the rig-link worker sends JSON.stringify of what it is
  // posted (a structured clone keeps the keys' order), so the same stringify here.
  await page.evaluate(() => {
    const post = Worker.prototype.postMessage;
    window.cdcrSent = [];
    Worker.prototype.postMessage = function (data, ...rest) {
      if (data?.type === "send") window.cdcrSent.push(JSON.stringify(data.message));
      return post.call(this, data, ...rest);
    };
  });
  await page.click("#rig-run");
  await page.waitForFunction(() => window.cdcrRig.mode === "experiment" && window.cdcrRig.run, null, { timeout: 10_000 });
  // The start_experiment message, as sent: the bridge's one-parse test (bridge/tests/one_parse.rs)
  // counts the core's deserialisations of exactly this text. CDCR_UPDATE_FIXTURES=1 rewrites it.
  const sent = (await page.evaluate(() => window.cdcrSent)).find((m) => JSON.parse(m).type === "start_experiment");
  assert.ok(sent, "the page sent start_experiment");
  const captured = sent.replace(/"id":\d+/, '"id":1') + "\n";
  const fixture = join(repo, "bridge/tests/fixtures/page-start-experiment.json");
  if (process.env.CDCR_UPDATE_FIXTURES === "1") writeFileSync(fixture, captured);
  assert.equal(captured, readFileSync(fixture, "utf8"),
    "the page's start_experiment differs from bridge/tests/fixtures/page-start-experiment.json: rerun with CDCR_UPDATE_FIXTURES=1 and commit it");
  const late = await panelPage(); // joining during the run
  const first = (await rigState()).tip;
  await page.waitForTimeout(1200);
  const later = await rigState();
  assert.equal(later.mode, "experiment", JSON.stringify({ why: later.why, errors: later.errors }));
  const moved = Math.hypot(...later.tip.map((v, i) => v - first[i]));
  assert.ok(moved > 0.2, `the rig's tip moved ${moved} cm in 1.2 s`);
  // The browser's prediction of the same configuration arrives, and the plot has both.
  await bothPlotted(page, 10);
  assert.equal(await page.locator("#rig-plot .uplot").count(), 1);
  assert.match(await page.locator("#rig-status").textContent(), /measured − predicted tip: \d+\.\d\d cm/);
  // Viewers predict the operator's run too: one from its run_started event, one that joined
  // during the run from GET /runs/{id}.json; their predictions are the operator's.
  for (const other of [viewer, late]) {
    await bothPlotted(other, 5);
    const [mine, theirs] = await Promise.all([page, other].map((p) => p.evaluate(() => ({ id: window.cdcrRig.run.id, error: window.cdcrRig.run.predicted.error }))));
    assert.equal(theirs.id, mine.id);
    assert.deepEqual(theirs.error, mine.error);
    await other.close();
  }
});

test("Escape e-stops; Reset clears it", { skip }, async () => {
  const pressed = Date.now();
  await page.keyboard.press("Escape");
  await page.waitForFunction(() => document.getElementById("rig").dataset.estop === "true", null, { timeout: SHOWN_MS });
  console.log(`Escape's E-STOP shown ${Date.now() - pressed} ms after the key`);
  assert.match(await page.locator("#rig-estop-state").textContent(), /E-STOP latched/);
  // Why, and how the drives took it: each was disabled and confirmed.
  await page.waitForFunction(() => /^why: e-stop command by client \d+$/.test(document.getElementById("rig-estop-reason").textContent), null, { timeout: SHOWN_MS });
  await page.waitForFunction(() => {
    const box = document.getElementById("rig-stop-report");
    return box.dataset.cause === "estop" && box.dataset.done === "true";
  }, null, { timeout: SHOWN_MS });
  assert.match(await page.locator("#rig-stop-report").textContent(), /E-stop .*: every drive confirmed/);
  assert.equal(await page.locator("#rig-stop-report li[data-confirmed=true]").count(), 4);
  const seen = await bridgeView();
  assert.deepEqual(seen, { hello_estop: true, estop: true, mode: "estopped" });

  await page.click("#rig-reset");
  await page.waitForFunction(() => document.getElementById("rig").dataset.estop === "false", null, { timeout: 5_000 });
  assert.doesNotMatch(await page.locator("#rig-estop-state").textContent(), /latched/);
  assert.equal(await page.locator("#rig-estop-reason").isHidden(), true);
  const after = await bridgeView();
  assert.equal(after.estop, false);
  assert.notEqual(after.mode, "estopped");
});

// The E-STOP bar as shown in `p`: its box against the viewport, its texts and data attributes.
const barShown = (p) => p.evaluate(() => {
  const bar = document.getElementById("rig-bar");
  const button = document.getElementById("rig-bar-estop");
  const r = bar.getBoundingClientRect();
  const b = button.getBoundingClientRect();
  // What is on top at the button's centre: the button, not the page under the bar.
  const onTop = document.elementFromPoint(b.left + b.width / 2, b.top + b.height / 2);
  return {
    hidden: bar.hidden, top: r.top, bottom: r.bottom, height: r.height, innerHeight, innerWidth,
    scrollWidth: document.documentElement.scrollWidth,
    // What sticks out on the right, for a failure's message.
    wide: [...document.querySelectorAll("body *")].filter((el) => el.getBoundingClientRect().right > innerWidth + 0.5 && !el.closest(".table-wrap"))
      .slice(0, 5).map((el) => `${el.tagName.toLowerCase()}${el.id ? `#${el.id}` : ""}${el.className && typeof el.className === "string" ? `.${el.className}` : ""} to ${el.getBoundingClientRect().right.toFixed(0)} px`),
    scrolledToEnd: Math.abs(window.scrollY + innerHeight - document.documentElement.scrollHeight) <= 1,
    // The page's last section ends above the bar: the bar covers none of it at the end.
    resultsBottom: document.getElementById("results").getBoundingClientRect().bottom,
    buttonOnTop: button.contains(onTop), disabled: button.disabled,
    mode: document.getElementById("rig-bar-mode").textContent,
    operator: document.getElementById("rig-bar-operator").textContent,
    operatorKind: bar.dataset.operator, banner: bar.dataset.banner,
    bannerText: document.getElementById("rig-bar-banner").textContent,
    bannerHidden: document.getElementById("rig-bar-banner").hidden,
  };
});

// Scrolls `p` to the bottom; the bar must be there, whole, inside the viewport and on top.
async function barAtBottom(p) {
  await p.evaluate(() => window.scrollTo(0, document.body.scrollHeight));
  await p.waitForFunction(() => Math.abs(window.scrollY + innerHeight - document.documentElement.scrollHeight) <= 1, null, { timeout: SHOWN_MS });
  const bar = await barShown(p);
  assert.equal(bar.hidden, false);
  assert.ok(bar.top >= 0 && bar.bottom <= bar.innerHeight + 0.5, `the bar at ${bar.top}–${bar.bottom} px, the viewport ${bar.innerHeight} px`);
  assert.ok(bar.scrolledToEnd);
  assert.ok(bar.resultsBottom <= bar.top + 0.5, `the page ends at ${bar.resultsBottom} px, under the bar at ${bar.top} px`);
  assert.ok(bar.buttonOnTop, "something covers the bar's E-STOP");
  assert.ok(bar.scrollWidth <= bar.innerWidth, `scrollWidth ${bar.scrollWidth} > innerWidth ${bar.innerWidth}: ${bar.wide.join(", ")}`);
  return bar;
}

test("the E-STOP bar stays on screen at the bottom of the page; its E-STOP latches the e-stop, a viewer's too (by keyboard)", { skip }, async () => {
  assert.equal((await rigState()).role, "operator");
  const bar = await barAtBottom(page);
  console.log(`E-STOP bar at 1400×1300: ${bar.height.toFixed(1)} px high`);
  assert.ok(bar.height <= 60, `the bar is ${bar.height} px high`);
  assert.equal(bar.disabled, false);
  assert.equal(bar.operator, "operator: you");
  assert.equal(bar.mode, "mode: idle");
  assert.equal(bar.bannerHidden, true, bar.bannerText);
  // Its E-STOP is the panel's: the same command, the same latch, the same reason.
  await page.click("#rig-bar-estop");
  await page.waitForFunction(() => document.getElementById("rig").dataset.estop === "true", null, { timeout: SHOWN_MS });
  await page.waitForFunction(() => /^E-STOP latched: e-stop command by client \d+\./.test(document.getElementById("rig-bar-banner").textContent), null, { timeout: SHOWN_MS });
  await page.waitForFunction(() => document.getElementById("rig-bar-mode").textContent === "mode: estopped", null, { timeout: SHOWN_MS });
  const latched = await barAtBottom(page); // still whole with its banner
  assert.equal(latched.banner, "estop");
  assert.equal(latched.bannerHidden, false);
  assert.equal((await bridgeView()).estop, true);
  await page.click("#rig-reset");
  await page.waitForFunction(() => document.getElementById("rig").dataset.estop === "false", null, { timeout: 5_000 });
  await page.waitForFunction(() => document.getElementById("rig-bar-banner").hidden, null, { timeout: SHOWN_MS });

  // A viewer on a phone: the bar fits 390 px without sideways scroll, says who the operator is,
  // and its E-STOP works (anyone may e-stop).
  const phone = await panelPage();
  try {
    await phone.setViewportSize({ width: 390, height: 844 });
    await phone.waitForFunction(() => document.getElementById("rig-bar").dataset.operator === "other", null, { timeout: SHOWN_MS });
    const small = await barAtBottom(phone);
    console.log(`E-STOP bar at 390×844: ${small.height.toFixed(1)} px high`);
    assert.ok(small.height <= 60, `the bar is ${small.height} px high at 390 px`);
    assert.match(small.operator, /^operator: client \d+$/);
    assert.notEqual(small.operator, `operator: client ${await phone.evaluate(() => window.cdcrRig.clientId)}`);
    const viewerId = await phone.evaluate(() => window.cdcrRig.clientId);
    // By keyboard alone: the bar comes after the page's content in the Tab order, so Tab from
    // the page's last controls (the plot chooser of Export PNG) reaches its E-STOP, which shows a focus ring; Enter
    // presses it.
    await phone.focus("#png-plot");
    let focus = null;
    for (let i = 0; i < 5 && focus?.id !== "rig-bar-estop"; i++) {
      await phone.keyboard.press("Tab");
      focus = await phone.evaluate(() => {
        const el = document.activeElement;
        const style = getComputedStyle(el);
        return { id: el.id, ring: style.outlineStyle !== "none" && parseFloat(style.outlineWidth) > 0 };
      });
    }
    assert.deepEqual(focus, { id: "rig-bar-estop", ring: true });
    const pressed = Date.now();
    await phone.keyboard.press("Enter");
    // The operator's page shows the viewer's e-stop (the rig itself stops within milliseconds
    // of the bridge reading it: bridge/tests/faults.rs measures that).
    await page.waitForFunction(() => document.getElementById("rig").dataset.estop === "true", null, { timeout: SHOWN_MS });
    console.log(`a viewer's E-STOP shown on the operator's page ${Date.now() - pressed} ms after its Enter`);
    await phone.waitForFunction((id) => document.getElementById("rig-bar-banner").textContent.startsWith(`E-STOP latched: e-stop command by client ${id}.`), viewerId, { timeout: SHOWN_MS });
    const phoneLatched = await barAtBottom(phone);
    assert.ok(phoneLatched.bottom <= phoneLatched.innerHeight + 0.5);
  } finally {
    await phone.close();
    await clearEstop();
  }
  assert.equal((await bridgeView()).estop, false);
});

test("jog moves the rig to a bend; a target beyond the limits is refused", { skip }, async () => {
  await clearEstop();
  assert.equal((await rigState()).role, "operator");
  await page.fill("#rig-jog-theta", "9");
  await page.click("#rig-jog");
  await page.waitForFunction(() => /out_of_range/.test(document.getElementById("rig-error").textContent), null, { timeout: 5_000 });
  await page.fill("#rig-jog-theta", "0.6");
  await page.fill("#rig-jog-alpha", "1.2");
  await page.click("#rig-jog");
  await page.waitForFunction(() => Array.isArray(window.cdcrRig.jogDone), null, { timeout: 20_000 });
  const { state } = await page.evaluate(() => ({ state: window.cdcrRig.state }));
  assert.ok(Math.abs(state[3] - 0.6) < 0.1, `θ = ${state[3]}`);
});

test("a run too slow for the bridge's machine is refused, and the panel says what to change", { skip }, async () => {
  await clearEstop();
  assert.equal((await rigState()).role, "operator");
  // QPSO-NMPC with 250 particles × 400 iterations at T = 10 ms: a step of 10⁵ predictions over
  // the horizon, far over the 5 ms (half the period) a step may take on any machine.
  for (const box of await page.locator("#controllers input[type=checkbox]").all()) {
    if ((await box.getAttribute("value") === "qpso-nmpc") !== await box.isChecked()) await box.click();
  }
  // The advanced parameters are folded by group: unfold them to fill them.
  await page.evaluate(() => { for (const d of document.querySelectorAll("details.group")) d.open = true; });
  await page.fill("#particles", "250");
  await page.fill("#iterations", "400");
  await page.fill("#period", "0.01");
  await page.click("#rig-run");
  await page.waitForFunction(() => /too_slow/.test(document.getElementById("rig-error").textContent), null, { timeout: 20_000 });
  const text = await page.locator("#rig-error").textContent();
  assert.match(text, /^start_experiment refused \(too_slow\): the controller's step took \d+\.\d ms on this machine, more than 5\.0 ms .*\. The rig did not move: .*sampling period T, fewer particles N or iterations/, text);
  assert.equal((await rigState()).mode, "idle");
});

test("the bridge killed and restarted: the panel reconnects and says so", { skip }, async () => {
  const port = new URL(bridge.url).port;
  await killBridge();
  await page.waitForFunction(() => /reconnecting in \d+ s/.test(document.getElementById("rig-connection").textContent), null, { timeout: 5_000 });
  assert.equal(await page.evaluate(() => document.getElementById("rig").dataset.connection), "reconnecting");
  assert.equal((await rigState()).role, "viewer");
  bridge = await startBridge(`127.0.0.1:${port}`);
  await page.waitForFunction(() => document.getElementById("rig").dataset.connection === "connected", null, { timeout: 20_000 });
  assert.match(await page.locator("#rig-connection").textContent(), /connected/);
  await page.waitForFunction(() => /round trip/.test(document.getElementById("rig-latency").textContent), null, { timeout: 5_000 });
});

// `cdcr-socketcand --sim --servo cia402`: a simulated rig in another process whose devices fail
// on command. Resolves to {child, addr, command, output, kill}: `command(line)` writes a fault
// command to its stdin and resolves once it answers `ok LINE`; `output()` is what it printed
// (with --report, every drive's state change and heartbeat loss: for a failure's message).
function startDaemon() {
  const child = spawn(daemonBin, ["--listen", "127.0.0.1:0", "--sim", "--servo", "cia402", "--report"], { stdio: ["pipe", "pipe", "pipe"] });
  let stderr = "";
  child.stderr.on("data", (d) => { stderr += d; });
  let out = "";
  const waiting = []; // [{line, resolve, reject}]
  child.stdout.on("data", (d) => {
    out += d;
    for (const w of waiting.splice(0)) {
      if (out.includes(`ok ${w.line}\n`)) w.resolve();
      else if (out.includes(`error ${w.line}`)) w.reject(new Error(`the daemon refused ${w.line}: ${out}`));
      else waiting.push(w);
    }
  });
  const command = (line) => new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error(`the daemon did not answer ${line} in 2 s: ${out}${stderr}`)), 2_000);
    waiting.push({ line, resolve: () => { clearTimeout(timer); resolve(); }, reject: (e) => { clearTimeout(timer); reject(e); } });
    child.stdin.write(`${line}\n`);
  });
  const kill = async () => {
    if (child.exitCode !== null || child.signalCode !== null) return;
    const exited = new Promise((resolve) => child.once("exit", resolve));
    child.kill("SIGKILL");
    await exited;
  };
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error(`the daemon did not start in 10 s: ${stderr}`)), 10_000);
    const first = () => {
      const m = out.match(/^listening (\S+)\n/);
      if (!m) return;
      clearTimeout(timer);
      child.stdout.off("data", first);
      resolve({ child, addr: m[1], command, output: () => `${out}${stderr}`, kill });
    };
    child.stdout.on("data", first);
    child.on("exit", (code) => { clearTimeout(timer); reject(new Error(`the daemon exited (${code}): ${stderr}`)); });
  });
}

// The panel's device list and latest stop, as shown.
const healthShown = (p) => p.evaluate(() => {
  const devices = [...document.querySelectorAll("#rig-devices li")].map((li) => ({ device: li.dataset.device, ok: li.dataset.ok, text: li.textContent }));
  const box = document.getElementById("rig-stop-report");
  const drives = [...box.querySelectorAll("li")].map((li) => ({ device: li.dataset.device, confirmed: li.dataset.confirmed, text: li.textContent }));
  return {
    devices, drives, stopDone: box.dataset.done, stopCause: box.dataset.cause, stopText: box.textContent,
    estop: document.getElementById("rig").dataset.estop,
    estopState: document.getElementById("rig-estop-state").textContent,
    reason: document.getElementById("rig-estop-reason").textContent,
    reasonHidden: document.getElementById("rig-estop-reason").hidden,
    frames: document.getElementById("rig-frames").textContent,
  };
});

// Waits for `fn` in page `p`; on a timeout, the error says what the panel showed.
async function waitShown(p, what, fn, arg, timeout) {
  try {
    await p.waitForFunction(fn, arg, { timeout });
  } catch (e) {
    const shown = await healthShown(p).catch(() => null);
    const state = await p.evaluate(() => ({ errors: window.cdcrRig.errors, faults: window.cdcrRig.health?.faults })).catch(() => null);
    throw new Error(`${what}: ${e.message}\nthe panel showed ${JSON.stringify(shown, null, 1)}\n${JSON.stringify(state, null, 1)}`);
  }
}

const allDevicesOk = () => {
  const items = [...document.querySelectorAll("#rig-devices li")];
  return items.length === 5 && items.every((li) => li.dataset.ok === "true");
};
// The rig is up: every device ok, the e-stop clear (an expression for the page).
const rigUp = `(${allDevicesOk})() && document.getElementById("rig").dataset.estop === "false"`;

// Presses Reset: the rig must come up and stay up for 300 ms (the failure's message has what
// the panel showed).
async function resetUntilUp(p, what) {
  const since = await p.evaluate(() => Date.now());
  await p.click("#rig-reset");
  const failed = `window.cdcrRig.errors.some((e) => e.at >= ${since} && /^(reset_estop refused|Rig fault)/.test(e.message))`;
  await waitShown(p, what, `(${rigUp}) || ${failed}`, null, 5_000);
  await p.waitForTimeout(300);
  if (await p.evaluate(rigUp)) return;
  const shown = await healthShown(p);
  const errors = await p.evaluate((since) => window.cdcrRig.errors.filter((e) => e.at >= since).map((e) => e.message), since);
  assert.fail(`${what}: the rig did not come up after the reset: ${JSON.stringify({ errors, shown }, null, 1)}`);
}

test("a drive falls silent: the panel shows the device, the e-stop's reason and the stop report", { skip: skipDaemon }, async () => {
  const daemon = await startDaemon();
  const own = { bridge: null, context: null };
  try {
    const rigConfig = join(dir, "rig-cia402.json");
    // Generous timeouts: this test is about what the panel shows, on a machine whose two cores
    // also run Chromium and the page's own simulation (the fault suite, bridge/tests/faults.rs,
    // measures the real bounds).
    writeFileSync(rigConfig, JSON.stringify({
      servo: "cia402",
      cia402: { heartbeat_timeout_ms: 600, consumer_time_ms: 600 },
      imu: { silence_limit_ms: 600 },
      socketcand_extra_timeout_ms: 100,
      // The simulated drives start where the stored zeros say (no power-up offsets).
      absolute_encoders: true,
    }));
    own.bridge = await startBridge("127.0.0.1:0", ["--rig", `socketcand:${daemon.addr}:can0,can1`, "--rig-config", rigConfig], join(dir, "faults.sqlite"));
    own.context = await browser.newContext({ viewport: { width: 1400, height: 1300 } });
    const p = await own.context.newPage();
    p.on("pageerror", (e) => console.error("page error:", e));
    await p.goto(own.bridge.url);
    await p.waitForFunction(() => document.body.dataset.state === "idle", null, { timeout: 30_000 });
    await p.waitForFunction(() => document.getElementById("rig").dataset.connection === "connected", null, { timeout: 15_000 });
    // The operator's token, for the resets.
    await p.fill("#rig-token", TOKEN);
    await p.click("#rig-take");
    await p.waitForFunction(() => document.getElementById("rig").dataset.role === "operator", null, { timeout: 5_000 });
    // Every device is heard and ok: the four drives, then the IMU.
    await waitShown(p, "every device ok at the start", rigUp, null, 10_000);
    const before = await healthShown(p);
    assert.deepEqual(before.devices.map((d) => d.device), ["CiA 402 node 1", "CiA 402 node 2", "CiA 402 node 3", "CiA 402 node 4", "MTi"]);
    for (const d of before.devices) assert.match(d.text, /^ok /, d.text);
    assert.equal(before.estop, "false");
    assert.equal(before.reasonHidden, true);
    assert.match(before.frames, /^frames on the rig's buses: 0 foreign \(no device's\), \d+ malformed$/);

    await daemon.command("silence servo 2");
    await waitShown(p, "node 2's fault shown", () => {
      const node2 = document.querySelector('#rig-devices li[data-device="CiA 402 node 2"]');
      const box = document.getElementById("rig-stop-report");
      return node2?.dataset.ok === "false" && document.getElementById("rig").dataset.estop === "true"
        && !document.getElementById("rig-estop-reason").hidden && box.dataset.done === "true";
    }, null, 5_000);
    const after = await healthShown(p);
    const node2 = after.devices.find((d) => d.device === "CiA 402 node 2");
    assert.match(node2.text, /^FAULT CiA 402 node 2 — .*silent/, node2.text);
    assert.match(after.estopState, /E-STOP latched/);
    assert.match(after.reason, /node 2/, after.reason);
    assert.equal(after.stopCause, "fault");
    assert.equal(after.drives.length, 4);
    for (const d of after.drives) {
      if (d.device === "CiA 402 node 2") {
        assert.equal(d.confirmed, "false", d.text);
        assert.match(d.text, /^CiA 402 node 2: quick stop → .*, not confirmed$/, d.text);
      } else {
        assert.equal(d.confirmed, "true", d.text);
        assert.match(d.text, /, confirmed (quick stop|disable|NMT stop)/, d.text);
      }
    }
    assert.match(after.stopText, /1 of 4 did not confirm: CiA 402 node 2/);
    assert.equal(await p.locator("#rig-stop-report li.unconfirmed").count(), 1);
    // The E-STOP bar's banner says it too, wherever the page is scrolled.
    await p.evaluate(() => window.scrollTo(0, document.body.scrollHeight));
    const bar = await barShown(p);
    assert.equal(bar.hidden, false);
    assert.ok(bar.top >= 0 && bar.bottom <= bar.innerHeight + 0.5, `the bar at ${bar.top}–${bar.bottom} px`);
    assert.equal(bar.banner, "estop");
    assert.equal(bar.bannerHidden, false);
    assert.match(bar.bannerText, /^E-STOP latched: .*node 2/, bar.bannerText);
    assert.equal(bar.mode, "mode: estopped");

    // The e-stop cannot be reset while node 2 is silent: the refusal is shown.
    const since = await p.evaluate(() => Date.now());
    await p.click("#rig-reset");
    await waitShown(p, "the reset refused", (since) => window.cdcrRig.errors.some((e) => e.at >= since && /^reset_estop refused/.test(e.message)), since, 5_000);
    const refusal = await p.evaluate((since) => window.cdcrRig.errors.find((e) => e.at >= since && /^reset_estop refused/.test(e.message)).message, since);
    assert.match(refusal, /node 2/, refusal);
    assert.equal(await p.locator("#rig-error").isVisible(), true);
    assert.equal(await p.evaluate(() => document.getElementById("rig").dataset.estop), "true");

    // Node 2 back: the reset enables the rig again, and every device is ok.
    await daemon.command("restore servo 2");
    await p.waitForTimeout(500);
    await resetUntilUp(p, "every device ok after the reset");
    const reset = await healthShown(p);
    assert.equal(reset.reasonHidden, true);
    assert.equal(await p.locator("#rig-bar-banner").isHidden(), true, await p.locator("#rig-bar-banner").textContent());
    assert.doesNotMatch(reset.estopState, /latched/);
    // The stop that was reported stays in view, marked as before the reset.
    assert.match(reset.stopText, /before the rig was enabled again/);
  } catch (e) {
    // The drives' side of it: their state changes and heartbeat losses.
    e.message += `\nthe daemon printed (last 40 lines):\n${daemon.output().trimEnd().split("\n").slice(-40).join("\n")}`;
    throw e;
  } finally {
    await own.context?.close();
    if (own.bridge) await killBridge(own.bridge);
    await daemon.kill();
  }
});

test("a rig whose zeros are unknown is commissioned from the panel: progress, then the zeros stored, and then it jogs", { skip }, async () => {
  const own = { bridge: null, context: null };
  try {
    const rigConfig = join(dir, "rig-commission.json");
    writeFileSync(rigConfig, "{}\n");
    own.bridge = await startBridge("127.0.0.1:0", ["--rig", "sim:commissioning", "--rig-config", rigConfig], join(dir, "commission.sqlite"));
    own.context = await browser.newContext({ viewport: { width: 1400, height: 1300 } });
    const p = await own.context.newPage();
    p.on("pageerror", (e) => console.error("page error:", e));
    await p.goto(own.bridge.url);
    await p.waitForFunction(() => document.getElementById("rig").dataset.connection === "connected", null, { timeout: 15_000 });
    await p.fill("#rig-token", TOKEN);
    await p.click("#rig-take");
    await p.waitForFunction(() => document.getElementById("rig").dataset.role === "operator", null, { timeout: 5_000 });
    // The panel says the zeros are unknown, and a jog is refused with what to do.
    await p.waitForFunction(() => document.getElementById("rig-commission-state").dataset.kind === "unknown", null, { timeout: 5_000 });
    assert.match(await p.textContent("#rig-commission-state"), /zeros are unknown since power-up: commission it/);
    await p.click("#rig-jog");
    await p.waitForFunction(() => /jog refused \(zero_unknown\)/.test(document.getElementById("rig-error").textContent), null, { timeout: 5_000 });
    assert.match(await p.textContent("#rig-error"), /Commission the rig first/);

    // Commission: the progress bar and the stage while it runs, then what it found.
    const started = Date.now();
    await p.click("#rig-commission");
    await p.waitForFunction(() => document.getElementById("rig-commission-state").dataset.kind === "progress"
      && !document.getElementById("rig-commission-progress").hidden, null, { timeout: 10_000 });
    const seen = new Set();
    while (Date.now() - started < 90_000) {
      const kind = await p.evaluate(() => document.getElementById("rig-commission-state").dataset.kind);
      if (kind !== "progress") break;
      const text = await p.textContent("#rig-commission-state");
      seen.add(text.match(/^Commissioning, ([a-z ]+) \(/)?.[1]);
      assert.equal(await p.isDisabled("#rig-commission"), true, "Commission is disabled while it runs");
      await p.waitForTimeout(200);
    }
    const text = await p.textContent("#rig-commission-state");
    console.log(`commissioned from the page in ${((Date.now() - started) / 1000).toFixed(1)} s, stages seen ${[...seen].join(", ")}: ${text}`);
    assert.match(text, /^Commissioned in [\d.]+ s: zeros .* turns, loads .* A; IMU tilt [\d.]+°.*; stored in .*rig-commission\.json \(the previous file kept as .*rig-commission\.json\.bak\)\.$/);
    for (const stage of ["take up", "tension"]) assert.ok(seen.has(stage), `the ${stage} stage was shown: ${[...seen]}`);
    assert.equal(await p.locator("#rig-commission-progress").isHidden(), true);
    // The file has the zeros; and now the rig jogs.
    const stored = JSON.parse(readFileSync(rigConfig, "utf8"));
    assert.equal(stored.spools.length, 4);
    assert.ok(stored.spools.some((s) => s.zero !== 0), JSON.stringify(stored.spools));
    await p.fill("#rig-jog-theta", "0.3");
    await p.click("#rig-jog");
    await p.waitForFunction(() => Array.isArray(window.cdcrRig.jogDone), null, { timeout: 20_000 });
  } finally {
    await own.context?.close();
    if (own.bridge) await killBridge(own.bridge);
  }
});
