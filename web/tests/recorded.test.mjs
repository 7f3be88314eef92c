// Recorded runs in the replay (issue 15): a CSV log chosen or dropped on the page, and a rig
// run from the bridge's run log replayed beside the browser's prediction of its configuration.
// Needs web/pkg/, web/node_modules/, target/release/cdcr (the CSV) and cdcr-bridge, as
// scripts/test-web.sh builds them.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { existsSync, mkdtempSync, readFileSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { repo, skip, TOKEN, startBridge, killBridge } from "./bridge.mjs";
import { pageSetUp, openPage } from "./setup.mjs";

const cdcr = process.env.CDCR_BIN ?? join(repo, "target/release/cdcr");
const skipCli = !process.env.CDCR_BIN && !existsSync(cdcr) ? `no cdcr at ${cdcr}` : false;
const env = pageSetUp();
let dir;

before(() => {
  dir = mkdtempSync(join(tmpdir(), "cdcr-recorded-test-"));
});

after(() => {
  if (dir) rmSync(dir, { recursive: true, force: true });
});

const open = (url) => openPage(env.browser, url, {
  context: { viewport: { width: 1400, height: 1000 } },
  ready: ["idle", "running", "done"],
});

const table = (page) => page.evaluate(() => [...document.querySelectorAll("#metrics tbody tr")].map((tr) => ({
  name: tr.querySelector("th").textContent,
  mean: Number(tr.querySelector('td[data-metric="mean_error_cm"]').dataset.value),
})));

test("a CSV log from `cdcr run --csv` replays in the view, the plots and the table; a broken one says what is wrong", { skip: skipCli }, async () => {
  const csv = join(dir, "mpc-circle.csv");
  const metrics = JSON.parse(execFileSync(cdcr, ["run", "--task", "circle", "--controller", "mpc", "--csv", csv, "--csv-timing"], { encoding: "utf8" }));
  const { page, errors, close } = await open(env.server.url);
  // A static page has no run log: no chooser, only the file.
  assert.equal(await page.locator("#recorded-runs-label").isHidden(), true);
  assert.equal(await page.locator("#recorded-file").isVisible(), true);
  await page.setInputFiles("#recorded-file", csv);
  await page.waitForFunction(() => document.body.dataset.state === "done" && window.cdcr.recorded, null, { timeout: 10_000 });
  const rows = await table(page);
  assert.equal(rows.length, 1);
  assert.match(rows[0].name, /recorded: mpc-circle\.csv/);
  assert.ok(Math.abs(rows[0].mean - metrics.mean_error_cm) < 1e-9, `${rows[0].mean} against ${metrics.mean_error_cm}`);
  const shown = await page.evaluate(() => ({
    steps: Number(document.getElementById("replay-pos").max) + 1,
    plots: document.querySelectorAll("#plot-error .uplot").length,
    replay: !document.getElementById("replay").disabled,
  }));
  assert.deepEqual(shown, { steps: metrics.steps, plots: 1, replay: true });
  // The replay plays it.
  await page.click("#replay");
  await page.waitForFunction(() => Number(document.getElementById("replay-pos").value) > 5, null, { timeout: 10_000 });
  // A file that is not a log.
  await page.setInputFiles("#recorded-file", { name: "notes.csv", mimeType: "text/csv", buffer: Buffer.from("a,b\n1,2\n") });
  await page.waitForFunction(() => !document.getElementById("alert").hidden, null, { timeout: 5_000 });
  assert.match(await page.locator("#alert").textContent(), /notes\.csv could not be replayed: not a cdcr log: no time_s or t_s/);
  const broken = readFileSync(csv, "utf8").split("\n");
  broken[7] = broken[7].replace(/,[^,]*$/, ",oops");
  await page.setInputFiles("#recorded-file", { name: "broken.csv", mimeType: "text/csv", buffer: Buffer.from(broken.join("\n")) });
  await page.waitForFunction(() => /broken\.csv/.test(document.getElementById("alert").textContent), null, { timeout: 5_000 });
  assert.match(await page.locator("#alert").textContent(), /line 8: solver_time_us is 'oops', not a number/);
  assert.deepEqual(errors, []);
  await close();
});

test("a rig run from the bridge's /runs replays beside its prediction", { skip }, async () => {
  const bridge = await startBridge("127.0.0.1:0", ["--rig", "sim"], join(dir, "runs.sqlite"));
  try {
    const { page, errors, close } = await open(bridge.url);
    // Before any run, the chooser says there is none.
    await page.waitForFunction(() => !document.getElementById("recorded-runs-label").hidden, null, { timeout: 10_000 });
    assert.equal(await page.locator("#recorded-runs option").first().textContent(), "no recorded runs yet");
    assert.equal(await page.locator("#open-recorded").isDisabled(), true);
    // A short run on the simulated rig: take control, run, stop after a second.
    await page.waitForFunction(() => document.getElementById("rig").dataset.connection === "connected", null, { timeout: 15_000 });
    await page.fill("#rig-token", TOKEN);
    await page.click("#rig-take");
    await page.waitForFunction(() => document.getElementById("rig").dataset.role === "operator", null, { timeout: 5_000 });
    await page.click("#rig-run");
    await page.waitForFunction(() => window.cdcrRig.mode === "experiment", null, { timeout: 10_000 });
    await page.waitForTimeout(1500);
    await page.click("#rig-stop");
    await page.waitForFunction(() => window.cdcrRig.mode !== "experiment", null, { timeout: 5_000 });
    // The chooser lists it within its 5 s refresh (or at once when it gets the focus).
    await page.waitForFunction(() => !document.getElementById("open-recorded").disabled && document.getElementById("recorded-runs").value !== "", null, { timeout: 10_000 });
    const option = await page.locator("#recorded-runs option").first().textContent();
    assert.match(option, /^\d+: circle, qpso-mpc, stopped, \d+ samples$/);
    await page.click("#open-recorded");
    await page.waitForFunction(() => document.body.dataset.state === "done" && window.cdcr.runs.length === 2, null, { timeout: 60_000 });
    const rows = await table(page);
    assert.match(rows[0].name, /^rig run \d+ \(stopped\)$/);
    assert.equal(rows[1].name, "qpso-mpc");
    const lengths = await page.evaluate(() => window.cdcr.runs.map((r) => r.columns.time.length));
    assert.ok(lengths[0] > 10 && lengths[1] > lengths[0], `recorded ${lengths[0]} samples, predicted ${lengths[1]} steps`);
    // Both in the error plot (a series each, beside the time axis), the recorded one first.
    const series = await page.evaluate(() => window.cdcr.plots.plots.error.series.map((s) => s.label));
    assert.deepEqual(series.slice(1), ["recorded", "qpso-mpc"]);
    assert.deepEqual(errors, []);
    await close();
  } finally {
    await killBridge(bridge);
  }
});
