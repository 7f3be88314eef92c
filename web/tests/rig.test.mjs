// End to end: the page's Rig panel against a real cdcr-bridge (`--rig sim`) in headless
// Chromium. Builds nothing: expects the bridge at $CDCR_BRIDGE_BIN (default
// target/release/cdcr-bridge; skipped when that default is missing and the variable is unset)
// and web/pkg/ and web/node_modules/ built, as scripts/test-web.sh does.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { spawn } from "node:child_process";
import { existsSync, mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";
import { serve } from "./serve.mjs";

const repo = fileURLToPath(new URL("../..", import.meta.url));
const bin = process.env.CDCR_BRIDGE_BIN ?? join(repo, "target/release/cdcr-bridge");
const skip = !process.env.CDCR_BRIDGE_BIN && !existsSync(bin) ? `no bridge at ${bin} (build it, or set CDCR_BRIDGE_BIN)` : false;
const TOKEN = `rig-test-${process.pid}-${Date.now()}`;

let browser, bridge, page, context, dir;

// Starts the bridge on `bind`; resolves to {child, url} once it prints its address.
function startBridge(bind) {
  const child = spawn(bin, ["--rig", "sim", "--bind", bind, "--db", join(dir, "runs.sqlite"), "--web-dir", join(repo, "web")], {
    env: { ...process.env, CDCR_BRIDGE_TOKEN: TOKEN, RUST_LOG: "warn" },
    stdio: ["ignore", "pipe", "pipe"],
  });
  let stderr = "";
  child.stderr.on("data", (d) => { stderr += d; });
  return new Promise((resolve, reject) => {
    let out = "";
    const timer = setTimeout(() => reject(new Error(`the bridge did not start in 15 s: ${stderr}`)), 15_000);
    child.stdout.on("data", (d) => {
      out += d;
      const m = out.match(/on (http:\/\/[0-9.:]+\/)/);
      if (m) { clearTimeout(timer); resolve({ child, url: m[1] }); }
    });
    child.on("exit", (code) => { clearTimeout(timer); reject(new Error(`the bridge exited (${code}): ${stderr}`)); });
  });
}

async function killBridge() {
  const { child } = bridge;
  if (child.exitCode !== null || child.signalCode !== null) return;
  const exited = new Promise((resolve) => child.once("exit", resolve));
  child.kill("SIGKILL");
  await exited;
}

before(async () => {
  if (skip) return;
  dir = mkdtempSync(join(tmpdir(), "cdcr-rig-test-"));
  bridge = await startBridge("127.0.0.1:0");
  browser = await chromium.launch({
    executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"],
  });
});

after(async () => {
  await context?.close();
  await browser?.close();
  if (bridge) await killBridge();
  if (dir) rmSync(dir, { recursive: true, force: true });
});

const rigState = () => page.evaluate(() => {
  const r = window.cdcrRig;
  return { connection: r.connection, role: r.role, estop: r.estop, mode: r.mode, tip: r.tip, run: r.run && { id: r.run.id, k: r.run.k, points: r.run.points, predicted: !!r.run.predicted } };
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
  return other;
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
  await page.click("#rig-run");
  await page.waitForFunction(() => window.cdcrRig.mode === "experiment" && window.cdcrRig.run, null, { timeout: 10_000 });
  const late = await panelPage(); // joining during the run
  const first = (await rigState()).tip;
  await page.waitForTimeout(1200);
  const later = await rigState();
  assert.equal(later.mode, "experiment");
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
  await page.keyboard.press("Escape");
  await page.waitForFunction(() => document.getElementById("rig").dataset.estop === "true", null, { timeout: 2_000 });
  assert.match(await page.locator("#rig-estop-state").textContent(), /E-STOP latched/);
  const seen = await bridgeView();
  assert.deepEqual(seen, { hello_estop: true, estop: true, mode: "estopped" });

  await page.click("#rig-reset");
  await page.waitForFunction(() => document.getElementById("rig").dataset.estop === "false", null, { timeout: 5_000 });
  assert.doesNotMatch(await page.locator("#rig-estop-state").textContent(), /latched/);
  const after = await bridgeView();
  assert.equal(after.estop, false);
  assert.notEqual(after.mode, "estopped");
});

test("jog moves the rig to a bend; a target beyond the limits is refused", { skip }, async () => {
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
