// The page's experiments on several workers (web/src/pool.js, issue 18's explore budget): four
// controllers side by side are shared out among the workers, and each gives the native core's
// digest, as on one worker; Step and Pause during a run answer once, with every run. Needs the
// bundle and a release cdcr as web/tests/page.test.mjs does.
import { test } from "node:test";
import assert from "node:assert/strict";
import { pageSetUp, openPage, nativeRun as native } from "./setup.mjs";

const env = pageSetUp();

// A page at `query` whose navigator says `cores` cores (the pool's size follows it).
const open = (query, cores) => openPage(env.browser, env.server.url + query, {
  context: { viewport: { width: 1400, height: 1300 } },
  init: [(n) => Object.defineProperty(navigator, "hardwareConcurrency", { get: () => n }), cores],
  // A link runs its experiment as it opens.
  ready: ["running", "done", "error"],
});

const CONTROLLERS = ["qpso-mpc", "pso-mpc", "mpc", "qpso-nmpc"];
const QUERY = `?v=3&task=circle&controller=qpso-mpc&plant=ideal&seed=0&compare=${CONTROLLERS.slice(1).join(",")}`;
const runs = (page) => page.evaluate(() => window.cdcr.runs.map((r) => ({ controller: r.controller, digest: r.digest, steps: r.columns.time.length })));
const workers = (page) => page.evaluate(() => window.cdcrBoot.pool.size);

test("four controllers on four workers, on two, and on one give the native digests, in the page's order", async () => {
  const expected = CONTROLLERS.map((c) => ({ controller: c, digest: native(["--task", "circle", "--controller", c, "--plant", "ideal", "--seed", "0"]).digest, steps: 125 }));
  for (const cores of [4, 2, 1]) {
    const { page, errors, close } = await open(QUERY, cores);
    await page.waitForFunction(() => document.body.dataset.state === "done", null, { timeout: 120_000 });
    assert.deepEqual(await runs(page), expected, `${cores} cores`);
    assert.equal(await workers(page), cores, `${cores} cores: workers`);
    assert.deepEqual(errors, []);
    await close();
  }
});

test("on two workers, a re-run places the runs by their last solver times: QPSO-NMPC alone", async () => {
  const { page, errors, close } = await open(QUERY, 2);
  const done = () => page.waitForFunction(() => document.body.dataset.state === "done", null, { timeout: 120_000 });
  await done();
  const placement = () => page.evaluate(() => window.cdcrBoot.pool.placement);
  // Before any result: in turn.
  assert.deepEqual(await placement(), [0, 1, 0, 1]);
  const first = await runs(page);
  await page.click("#run");
  await done();
  const again = await placement();
  const nmpc = again[CONTROLLERS.indexOf("qpso-nmpc")];
  assert.deepEqual(again.filter((w) => w === nmpc).length, 1, `QPSO-NMPC shares its worker: ${again}`);
  assert.deepEqual(await runs(page), first, "the same runs, bit for bit");
  assert.deepEqual(errors, []);
  await close();
});

test("on two workers, Step during a run and Pause answer with every run, once each", async () => {
  const { page, errors, close } = await open(QUERY.replace("task=circle", "task=spiral"), 2);
  // Every merged result the page is given, counted in the page.
  await page.evaluate(() => {
    const worker = window.cdcrBoot.pool;
    const onmessage = worker.onmessage;
    window.poolResults = [];
    worker.onmessage = (e) => {
      if (e.data.type === "result") window.poolResults.push(e.data.runs.map((r) => r.columns.time.length));
      onmessage(e);
    };
  });
  await page.waitForFunction(() => document.getElementById("progress").value >= 40);
  await page.click("#step");
  await page.waitForFunction(() => document.body.dataset.state === "paused");
  await page.waitForTimeout(500);
  const results = await page.evaluate(() => window.poolResults);
  // The pause's result, then the step's: four runs each, one step further in the second (a
  // run that has finished, 628 steps of the spiral, stays finished).
  assert.equal(results.length, 2, JSON.stringify(results));
  assert.ok(results.every((r) => r.length === 4));
  assert.ok(results[0].some((n) => n < 628), `every run finished before the step: ${JSON.stringify(results)}`);
  for (let i = 0; i < 4; i++) assert.equal(results[1][i], Math.min(results[0][i] + 1, 628), JSON.stringify(results));
  // Step again while paused: one more result.
  await page.click("#step");
  await page.waitForFunction(() => window.poolResults.length === 3);
  await page.waitForTimeout(300);
  assert.equal(await page.evaluate(() => window.poolResults.length), 3);
  await page.click("#reset");
  assert.deepEqual(errors, []);
  await close();
});
