// End-to-end tests of the teaching page as a visitor meets it (issue 15): the first screen at
// desktop and phone sizes, the phone layout, the folded advanced parameters, the numbers, and
// the bugs a visitor hit (each with its test). Run with `node --test web/tests/` as
// scripts/test-web.sh does (needs web/pkg/ and web/node_modules/).
import { test } from "node:test";
import assert from "node:assert/strict";
import { pageSetUp, openPage, waitDone } from "./setup.mjs";

const env = pageSetUp();

const DESKTOP = { width: 1440, height: 900 };
const PHONE = { width: 390, height: 844 };

// A fresh page at `query` in a `viewport`, once ready, with console errors collected.
const open = (query = "", viewport = DESKTOP, { unfold = false } = {}) => openPage(env.browser, env.server.url + query, {
  context: { viewport, isMobile: viewport.width < 500, hasTouch: viewport.width < 500 },
  ready: ["idle", "running", "paused", "done", "error"],
  unfold,
});

const state = (page) => page.evaluate(() => document.body.dataset.state);
const digests = (page) => page.evaluate(() => window.cdcr.runs.map((r) => r.digest));
const rows = (page) => page.evaluate(() => [...document.querySelectorAll("#metrics tbody th")].map((th) => th.textContent));

// A run long enough to act on while it goes: the spiral on the lab robot, 200 iterations.
async function startLongRun(page) {
  await page.selectOption("#task", "spiral");
  await page.selectOption("#plant", "lab");
  await page.evaluate(() => { document.getElementById("group-params").open = true; });
  await page.fill("#iterations", "200");
  await page.click("#run");
  await page.waitForFunction(() => document.body.dataset.state === "running" && document.getElementById("progress").value > 0, null, { timeout: 30_000 });
}

// ---- the first screen and the phone layout ---------------------------------------------

for (const [name, viewport] of [["1440×900", DESKTOP], ["390×844", PHONE]]) {
  test(`at ${name}, the robot view and Run are on the first screen, with the paper named`, async () => {
    const { page, errors, close } = await open("", viewport);
    const run = await page.locator("#run").boundingBox();
    const view = await page.locator("#view").boundingBox();
    console.log(`${name}: Run at y = ${run.y.toFixed(0)}–${(run.y + run.height).toFixed(0)} px, view at y = ${view.y.toFixed(0)}–${(view.y + view.height).toFixed(0)} px`);
    assert.ok(run.y >= 0 && run.y + run.height <= viewport.height, `Run at y = ${run.y}`);
    assert.ok(view.y + view.height / 2 <= viewport.height, `the view at y = ${view.y}`);
    assert.ok(run.width >= 60 && run.height >= 30, `Run is ${run.width}×${run.height}: not prominent`);
    // The paper, named and linked, and what the visitor is looking at.
    const link = page.locator("#paper-link");
    assert.match(await link.getAttribute("href"), /10\.3389\/fnbot\.2022\.1014163/);
    assert.match(await page.textContent("header"), /Chen, Qin and Li \(2022\)/);
    assert.match(await page.textContent("#what"), /What you are looking at/);
    assert.ok((await page.locator("#what").boundingBox()).y < viewport.height);
    // The swarm panel is not an empty box before a run: a still, drawn, and a caption.
    const swarm = await page.evaluate(() => {
      const c = document.getElementById("swarm");
      const px = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
      let ink = 0;
      for (let i = 0; i < px.length; i += 4) if (px[i] < 200 || px[i + 2] < 200) ink++;
      return { still: c.dataset.still, ink, status: document.getElementById("swarm-status").textContent };
    });
    assert.equal(swarm.still, "true");
    assert.ok(swarm.ink > 200, `only ${swarm.ink} drawn pixels on the swarm canvas`);
    assert.match(swarm.status, /Run/);
    assert.deepEqual(errors, []);
    await close();
  });
}

test("on a phone (360–414 px) the page never scrolls sideways, before and after a run", async () => {
  for (const width of [360, 390, 414]) {
    const { page, errors, close } = await open("", { width, height: 844 });
    const fits = () => page.evaluate(() => [document.documentElement.scrollWidth, window.innerWidth]);
    let [scroll, inner] = await fits();
    assert.ok(scroll <= inner, `${width} px: the page is ${scroll} px wide`);
    if (width === 390) {
      // With results: the metrics table and the plots.
      await page.check('input[name=controller][value="mpc"]');
      await page.click("#run");
      await waitDone(page);
      await page.waitForTimeout(200);
      [scroll, inner] = await fits();
      console.log(`390 px after a run: scrollWidth ${scroll}, innerWidth ${inner}`);
      assert.ok(scroll <= inner, `after a run the page is ${scroll} px wide at ${inner}`);
      const plot = await page.locator("#plot-error").boundingBox();
      assert.ok(plot.x + plot.width <= inner, `the error plot ends at ${plot.x + plot.width}`);
      // The view comes before the form.
      const [view, form] = await Promise.all([page.locator("#view").boundingBox(), page.locator("#form").boundingBox()]);
      assert.ok(view.y < form.y);
    }
    assert.deepEqual(errors, []);
    await close();
  }
});

// ---- advanced parameters, folded, errors tied to their inputs ---------------------------

test("advanced parameters are folded by group; an error unfolds its group and is tied to its input", async () => {
  const { page, close } = await open();
  const open_ = () => page.evaluate(() => [...document.querySelectorAll("details.group")].map((d) => d.open));
  assert.deepEqual(await open_(), [false, false, false, false, false]);
  assert.equal(await page.locator("#particles").isVisible(), false);
  // A bad value set without unfolding (as a shared link or a script might).
  await page.evaluate(() => { document.getElementById("particles").value = "2.5"; });
  await page.click("#run");
  assert.equal(await state(page), "idle");
  assert.equal(await page.locator("#particles").isVisible(), true, "the group with the error stays folded");
  assert.equal(await page.getAttribute("#particles", "aria-invalid"), "true");
  assert.match(await page.getAttribute("#particles", "aria-describedby"), /err-particles/);
  assert.match(await page.textContent("#err-particles"), /whole number/);
  await page.fill("#particles", "40");
  await page.click("#run");
  assert.equal(await page.getAttribute("#particles", "aria-invalid"), null);
  await page.click("#reset");
  await close();
});

// ---- the bugs ----------------------------------------------------------------------------

test("a lab-ekf link (Share) opens in a fresh page and replays the same run", async () => {
  const first = await open();
  await first.page.selectOption("#plant", "lab-ekf");
  await first.page.uncheck('input[name=controller][value="qpso-mpc"]');
  await first.page.check('input[name=controller][value="mpc"]');
  await first.page.click("#run");
  await waitDone(first.page);
  const expected = await digests(first.page);
  await first.page.click("#share");
  const url = await first.page.inputValue("#share-url");
  assert.match(url, /plant=lab-ekf/);
  assert.doesNotMatch(url, /estimator/);
  await first.close();
  const second = await open(url.slice(url.indexOf("?")));
  assert.equal(await second.page.locator("[role=alert]").isHidden(), true, await second.page.textContent("#alert"));
  await waitDone(second.page);
  assert.equal(await second.page.inputValue("#plant"), "lab-ekf");
  assert.deepEqual(await digests(second.page), expected);
  assert.deepEqual(second.errors, []);
  await second.close();
});

test("per-axis weights from a link survive an edit to another field", async () => {
  const { page, errors, close } = await open("?v=3&task=circle&controller=mpc&plant=ideal&seed=0&controller.weights.state=2,1.5,2,5,7&controller.weights.increment=0.05,0.08&compare=pso-mpc");
  await waitDone(page);
  await page.fill("#seed", "1");
  await page.click("#run");
  await waitDone(page);
  const configs = await page.evaluate(() => window.cdcr.configs);
  assert.equal(configs[0].seed, 1);
  for (const config of configs) {
    assert.deepEqual(config.controller.weights.state, [2, 1.5, 2, 5, 7]);
    assert.deepEqual(config.controller.weights.increment, [0.05, 0.08]);
  }
  // An edit to the weights field itself applies (to the axes it stands for).
  await page.evaluate(() => { document.getElementById("group-weights").open = true; });
  await page.fill("#w_angle", "9");
  await page.click("#run");
  await waitDone(page);
  assert.deepEqual(await page.evaluate(() => window.cdcr.configs[0].controller.weights.state), [2, 1.5, 2, 9, 9]);
  assert.deepEqual(errors, []);
  await close();
});

test("compare= is de-duplicated and capped to the controllers the core has", async () => {
  const base = "?v=3&task=setpoint&controller=mpc&plant=ideal&seed=0";
  const { page, close } = await open(`${base}&compare=mpc,mpc,mpc,pso-mpc,pso-mpc`);
  await waitDone(page);
  assert.deepEqual(await rows(page), ["mpc", "pso-mpc"]);
  // The page's controllers are the core's (through the bindings).
  const [core, boxes] = await page.evaluate(async () => {
    // The core on its own (the page's is inside its bundle, dist/page.js).
    const wasm = await import("./pkg/cdcr_wasm.js");
    await wasm.default({ module_or_path: "./pkg/cdcr_wasm_bg.wasm" });
    return [wasm.controllerNames(), [...document.querySelectorAll("input[name=controller]")].map((b) => b.value)];
  });
  assert.deepEqual(boxes, core);
  await close();
  // 2,000 entries: one run, quickly.
  const many = await open(`${base}&compare=${"mpc,".repeat(2000)}`);
  const started = Date.now();
  await waitDone(many.page);
  assert.deepEqual(await rows(many.page), ["mpc"]);
  assert.ok(Date.now() - started < 20_000);
  await many.close();
});

test("an empty or rejected seed is refused beside the field and beside Run, never run as 0", async () => {
  const { page, close } = await open();
  for (const [text, message] of [["", /enter a whole number/], ["1e400", /not a number this box can hold|whole number/], ["9007199254740993", /above 2⁵³−1/], ["-1", /whole number/]]) {
    await page.fill("#seed", text);
    await page.click("#run");
    assert.equal(await state(page), "idle", `seed '${text}' ran`);
    assert.match(await page.textContent("#err-seed"), message, `seed '${text}'`);
    assert.equal(await page.getAttribute("#seed", "aria-invalid"), "true");
    // Feedback beside Run: a summary that names the field.
    const problems = page.locator("#run-problems");
    assert.equal(await problems.isVisible(), true);
    assert.match(await problems.textContent(), /Not run.*Seed/);
    const [run, box] = await Promise.all([page.locator("#run").boundingBox(), problems.boundingBox()]);
    assert.ok(Math.abs(box.y - run.y) < 120, `the message is ${box.y - run.y} px from Run`);
    assert.match(await page.textContent("#status"), /not run/);
  }
  await page.fill("#seed", "9007199254740991");
  await page.click("#run");
  assert.equal(await page.locator("#run-problems").isHidden(), true);
  assert.equal(await page.evaluate(() => window.cdcr.configs[0].seed), 2 ** 53 - 1);
  await page.click("#reset");
  await close();
});

test("a link's seed above 2⁵³ is refused, not rounded; alerts carry no Rust debug formatting", async () => {
  const big = await open("?v=3&task=circle&controller=mpc&plant=ideal&seed=9007199254740993");
  const alert = big.page.locator("[role=alert]");
  assert.equal(await alert.isVisible(), true);
  assert.match(await alert.textContent(), /seed 9007199254740993 is above 2\^53 - 1/);
  assert.equal(await big.page.inputValue("#seed"), "0");
  assert.equal(await state(big.page), "idle");
  await big.close();
  for (const query of ["?v=99&task=circle", "?task=circle&controller=mpc"]) {
    const { page, close } = await open(query);
    const text = await page.textContent("[role=alert]");
    assert.match(text, /could not be read.*version/);
    assert.doesNotMatch(text, /Some\(|None\b|\\"/, text);
    await close();
  }
});

test("Reset during a run leaves no stale progress", async () => {
  const { page, errors, close } = await open();
  await startLongRun(page);
  await page.click("#reset");
  await page.waitForTimeout(600); // messages already on their way arrive and are dropped
  assert.equal(await state(page), "idle");
  assert.equal(await page.textContent("#status"), "reset");
  assert.equal(await page.evaluate(() => document.getElementById("progress").value), 0);
  assert.deepEqual(await rows(page), []);
  assert.deepEqual(errors, []);
  await close();
});

test("Step during a run pauses it and steps on, keeping the run", async () => {
  const { page, errors, close } = await open();
  await startLongRun(page);
  await page.waitForFunction(() => document.getElementById("progress").value >= 5);
  const before = await page.evaluate(() => document.getElementById("progress").value);
  await page.click("#step");
  await page.waitForFunction(() => document.body.dataset.state === "paused" && /paused at/.test(document.getElementById("status").textContent));
  await page.waitForTimeout(300);
  const [after, steps] = await page.evaluate(() => [document.getElementById("progress").value, window.cdcr.runs[0].columns.time.length]);
  assert.ok(after > before, `progress went from ${before} to ${after}`);
  assert.ok(steps > 1, `the run was thrown away: ${steps} steps logged`);
  await page.click("#reset");
  assert.deepEqual(errors, []);
  await close();
});

test("switching task during a run stops it; the old run does not finish under the new form", async () => {
  const { page, errors, close } = await open();
  await startLongRun(page);
  await page.selectOption("#task", "circle");
  assert.equal(await state(page), "idle");
  assert.match(await page.textContent("#status"), /task changed/);
  await page.waitForTimeout(800);
  assert.equal(await state(page), "idle");
  assert.deepEqual(await rows(page), []);
  assert.deepEqual(errors, []);
  await close();
});

// ---- numbers -----------------------------------------------------------------------------

// ---- guided lessons -----------------------------------------------------------------------

test("every lesson opens from its link: its text beside Run, its controls open and the rest folded, and it runs", async () => {
  const { page: first, close: closeFirst } = await open();
  const lessons = await first.evaluate(async () => (await import("./src/lessons.js")).LESSONS.map((l) => ({
    id: l.id, title: l.title, groups: l.groups, step: !!l.step, explore: !!l.explore, variants: l.variants.length, controllers: l.variants[0].controllers,
  })));
  // The menu lists them all, each a shareable link.
  const menu = await first.evaluate(() => [...document.querySelectorAll("#lesson-list a")].map((a) => a.getAttribute("href")));
  assert.deepEqual(menu, lessons.map((l) => `?lesson=${l.id}`));
  await closeFirst();
  assert.ok(lessons.length >= 5);
  for (const lesson of lessons) {
    const { page, errors, close } = await open(`?lesson=${lesson.id}`);
    await page.waitForFunction(() => ["running", "done", "paused"].includes(document.body.dataset.state), null, { timeout: 30_000 });
    const shown = await page.evaluate(() => ({
      hidden: document.getElementById("lesson").hidden,
      title: document.getElementById("lesson-title").textContent,
      text: document.getElementById("lesson-text").textContent,
      open: [...document.querySelectorAll("details.group")].filter((d) => d.open).map((d) => d.id),
      controllers: [...document.querySelectorAll("input[name=controller]:checked")].map((c) => c.value),
      explore: document.getElementById("explore").checked,
      variants: [...document.querySelectorAll("#lesson-variants a")].map((a) => a.getAttribute("href")),
      current: document.querySelector("#lesson-variants a[aria-current=page]")?.getAttribute("href"),
    }));
    assert.equal(shown.hidden, false, lesson.id);
    assert.equal(shown.title, lesson.title);
    assert.ok(shown.text.length > 200, `${lesson.id}: a paragraph`);
    assert.deepEqual(shown.open, lesson.groups, `${lesson.id}: the groups open`);
    assert.deepEqual(shown.controllers.sort(), [...lesson.controllers].sort());
    assert.equal(shown.explore, lesson.explore);
    assert.equal(shown.variants.length, lesson.variants);
    assert.equal(shown.current, `?lesson=${lesson.id}`);
    if (lesson.step) {
      // Prepared, one step taken: the swarm panel has that step's swarm.
      await page.waitForFunction(() => document.body.dataset.state === "paused" && /paused at \d+ \//.test(document.getElementById("status").textContent), null, { timeout: 30_000 });
      assert.match(await page.locator("#status").textContent(), /^paused at [1-9]\d* \//);
    }
    assert.deepEqual(errors, [], lesson.id);
    await close();
  }
});

test("a lesson's variants and the menu open without a reload; each variant's link gives its experiment", async () => {
  const { page, errors, close } = await open();
  await page.evaluate(() => { window.sameDocument = true; });
  await page.click("#lesson-menu summary");
  await page.click('#lesson-list a[data-lesson="tie"]');
  await page.waitForFunction(() => document.getElementById("lesson").dataset.lesson === "tie");
  assert.equal(new URL(page.url()).search, "?lesson=tie");
  assert.equal(await page.inputValue("#control"), "1");
  await page.click('#lesson-variants a[href="?lesson=tie&variant=1"]');
  await page.waitForFunction(() => document.getElementById("lesson").dataset.variant === "1");
  assert.equal(await page.inputValue("#control"), "2");
  await page.click('#lesson-variants a[href="?lesson=tie&variant=3"]');
  await page.waitForFunction(() => document.getElementById("lesson").dataset.variant === "3");
  assert.deepEqual([await page.inputValue("#particles"), await page.inputValue("#iterations")], ["3", "3"]);
  assert.equal(await page.evaluate(() => window.sameDocument), true, "the page was not reloaded");
  await waitDone(page);
  assert.deepEqual(await rows(page), ["qpso-mpc", "pso-mpc", "mpc"]);
  // The weights lesson: explore mode on; C × 100 is the paper's C times 100.
  const paperC = Number(await page.evaluate(async () => {
    // The core on its own (the page's is inside its bundle, dist/page.js).
    const core = await import("./pkg/cdcr_wasm.js");
    await core.default({ module_or_path: "./pkg/cdcr_wasm_bg.wasm" });
    const { paperConfig } = core;
    return JSON.parse(paperConfig("circle", "qpso-mpc", "ideal", 0n)).controller.weights.increment[0];
  }));
  await page.goto(`${env.server.url}?lesson=weights&variant=1`);
  await page.waitForFunction(() => document.body.dataset.state !== "loading", null, { timeout: 30_000 });
  assert.equal(Number(await page.inputValue("#w_increment")), paperC * 100);
  assert.equal(await page.isChecked("#explore"), true);
  // The servo lesson's slow variant: 33.3 rpm at the output, on the lab robot.
  await page.goto(`${env.server.url}?lesson=servo&variant=1`);
  await page.waitForFunction(() => document.body.dataset.state !== "loading", null, { timeout: 30_000 });
  assert.equal(await page.inputValue("#output_speed"), "33.3");
  assert.equal(await page.inputValue("#plant"), "lab");
  assert.equal(await page.inputValue("#task"), "spiral");
  assert.deepEqual(errors, []);
  await close();
});

test("an unknown lesson or variant says so and shows the default experiment", async () => {
  for (const [query, said] of [["?lesson=nope", /no lesson 'nope'.*table2/], ["?lesson=tie&variant=9", /variants 0 to 3/]]) {
    const { page, close } = await open(query);
    assert.match(await page.locator("#alert").textContent(), said);
    assert.equal(await page.locator("#lesson").isHidden(), true);
    assert.equal(await page.inputValue("#task"), "circle");
    await close();
  }
});

test("explore mode: an edit re-runs the experiment and updates the metrics without Run; a run in flight is superseded", async () => {
  const { page, errors, close } = await open();
  const mean = () => page.evaluate(() => document.querySelector('#metrics td[data-metric="mean_error_cm"]')?.dataset.value ?? null);
  await page.evaluate(() => { window.runPressed = 0; document.getElementById("run").addEventListener("click", () => window.runPressed++); });
  await page.check("#explore");
  await waitDone(page);
  const first = { mean: await mean(), digest: (await digests(page))[0] };
  assert.ok(first.mean !== null, "turning explore on ran the experiment");
  // One edit: the metrics change, nobody pressed Run.
  await page.evaluate(() => { document.getElementById("group-weights").open = true; });
  await page.fill("#w_increment", "20");
  await page.waitForFunction((d) => document.body.dataset.state === "done" && window.cdcr.runs[0]?.digest !== d, first.digest, { timeout: 30_000 });
  const edited = { mean: await mean(), digest: (await digests(page))[0] };
  assert.notEqual(edited.mean, first.mean);
  // Three edits in a row: the runs in flight are superseded; what is shown is the last edit's.
  for (const v of ["1", "3", "7"]) await page.fill("#w_angle", v);
  await page.waitForFunction(() => document.body.dataset.state === "done", null, { timeout: 30_000 });
  await page.waitForTimeout(300); // no late result of a superseded run replaces it
  const last = (await digests(page))[0];
  const shown = await mean();
  // The same form with Run (explore off) gives the same run.
  await page.uncheck("#explore");
  await page.click("#run");
  await page.waitForFunction(() => document.body.dataset.state === "running", null, { timeout: 10_000 }).catch(() => {});
  await waitDone(page);
  assert.equal((await digests(page))[0], last);
  assert.equal(await mean(), shown);
  const explored = await page.evaluate(() => window.cdcr.explored.length);
  assert.ok(explored >= 3, `${explored} explore redraws`);
  assert.equal(await page.evaluate(() => window.runPressed), 1, "Run pressed only for the check");
  assert.deepEqual(errors, []);
  await close();
});

test("a plot's axis is clipped to a robust range, with the values off it marked and counted", async () => {
  const { page, errors, close } = await open();
  const ranges = await page.evaluate(async () => {
    const { robustRange } = await import("./src/plots.js");
    const flat = Array.from({ length: 200 }, (_, i) => 100 + (i % 7));
    return {
      // A first step 250× the others: clipped above, never below zero.
      spike: robustRange([25_000, ...flat]),
      // Ordinary spread: left to uPlot.
      plain: robustRange(flat),
      // A smooth transient (a set-point's decay) is data, not an outlier.
      decay: robustRange(Array.from({ length: 200 }, (_, i) => 10 * Math.exp(-i / 40))),
    };
  });
  assert.equal(ranges.plain, null);
  assert.equal(ranges.decay, null);
  assert.ok(ranges.spike.max < 200 && ranges.spike.max >= 106 && ranges.spike.min >= 0, JSON.stringify(ranges.spike));
  // A run whose solver time has a first-step spike: the solver plot's axis stops below it.
  const drawn = await page.evaluate(() => {
    const n = 120;
    const col = (f) => Float64Array.from({ length: n }, (_, i) => f(i));
    const columns = {
      time: col((i) => i * 0.02), error: col((i) => 0.5 + 0.01 * (i % 5)), theta: col(() => 0.5), alpha: col(() => 0.1),
      ref_theta: col(() => 0.5), ref_alpha: col(() => 0.1), dl1: col(() => 0), dl2: col(() => 0), dl3: col(() => 0), dl4: col(() => 0),
      solver_time_us: col((i) => (i === 0 ? 27_000 : 60 + (i % 9))),
    };
    window.cdcr.plots.draw([{ controller: "qpso-mpc", columns }], ["#1f77b4"]);
    const solver = window.cdcr.plots.plots.solver;
    const note = document.querySelector("#plot-solver .plot-note");
    return { max: solver.scales.y.max, note: note?.textContent, count: note?.dataset.outliers, errorNote: !!document.querySelector("#plot-error .plot-note") };
  });
  assert.ok(drawn.max < 100, `the solver axis goes to ${drawn.max} µs`);
  assert.equal(drawn.count, "1");
  assert.match(drawn.note, /1 value off the axis .*27,000 µs \(qpso-mpc, t = 0 s\)/);
  assert.equal(drawn.errorNote, false, "the error plot had nothing to clip");
  assert.deepEqual(errors, []);
  await close();
});

test("errors to 3 significant figures (more only where controllers differ below that); solver times to the timer's resolution", async () => {
  const { page, close } = await open("?v=3&task=circle&controller=qpso-mpc&plant=ideal&seed=0&compare=pso-mpc,mpc");
  await waitDone(page);
  const [cells, resolution] = await page.evaluate(() => [
    [...document.querySelectorAll("#metrics td[data-metric]")].map((td) => ({ metric: td.dataset.metric, value: Number(td.dataset.value), text: td.textContent })),
    window.cdcr.timerResolutionUs,
  ]);
  const sig = (text) => text.replace(/^[-0.]+/, "").replace(".", "").length;
  for (const { metric, value, text } of cells) {
    if (metric === "solver_time_median_us") {
      const steps = Number(text) / resolution;
      assert.ok(Math.abs(steps - Math.round(steps)) < 1e-6, `${text} µs is not a multiple of the ${resolution} µs resolution`);
      continue;
    }
    if (!Number.isFinite(value)) continue;
    assert.ok(Math.abs(Number(text) - value) <= 0.5 * 10 ** (Math.floor(Math.log10(Math.abs(value) || 1)) - sig(text) + 1) + 1e-12, `${text} for ${value}`);
    if (sig(text) > 3) {
      // More digits only where another controller's value would print the same.
      const same = cells.filter((c) => c.metric === metric && c.value !== value && Number(c.value.toPrecision(3)) === Number(value.toPrecision(3)));
      assert.ok(same.length, `${metric}: ${text} has more than 3 significant figures for no reason`);
    }
  }
  // Different values never print the same.
  for (const a of cells) for (const b of cells) {
    if (a.metric === b.metric && a.metric !== "solver_time_median_us" && a.value !== b.value) assert.notEqual(a.text, b.text, `${a.metric}: ${a.value} and ${b.value}`);
  }
  await close();
});

// ---- keyboard only -------------------------------------------------------------------------

// What has the focus: its id, or what it is (a lesson link's lesson, a group's summary), and
// whether a focus ring shows (an outline that is not `none`, or a box shadow).
const focused = (page) => page.evaluate(() => {
  const el = document.activeElement;
  if (!el || el === document.body) return null;
  const style = getComputedStyle(el);
  const ring = (style.outlineStyle !== "none" && parseFloat(style.outlineWidth) > 0) || style.boxShadow !== "none";
  const name = el.id
    || (el.tagName === "SUMMARY" ? `summary:${el.parentElement.id}` : "")
    || (el.matches("a[href^='?lesson=']") ? `lesson:${new URLSearchParams(el.getAttribute("href")).get("lesson")}` : "")
    || (el.name ? `${el.name}=${el.value}` : "")
    || `${el.tagName.toLowerCase()}:${el.textContent.trim().slice(0, 20)}`;
  const box = el.getBoundingClientRect();
  return { name, ring, visible: box.width > 0 && box.height > 0 };
});

test("keyboard only: Tab reaches the lessons, Run, Explore, the CSV picker and the form in reading order, each with a focus ring; Enter opens a lesson, Space turns Explore on", async () => {
  const { page, errors, close } = await open();
  const order = [];
  for (let i = 0; i < 120; i++) {
    await page.keyboard.press("Tab");
    const f = await focused(page);
    if (!f || order.some((o) => o.name === f.name)) break; // back at the start
    order.push(f);
  }
  const names = order.map((o) => o.name);
  const expected = ["paper-link", "summary:lesson-menu", "run", "step", "reset", "explore", "reset-view",
    "recorded-file", "drawing", "task", "controller=qpso-mpc", "controller=mpc", "plant", "seed", "summary:group-params", "summary:group-plant", "share"];
  let at = -1;
  for (const name of expected) {
    const i = names.indexOf(name);
    assert.ok(i > at, `${name} is ${i < 0 ? "not reached by Tab" : `reached out of order (at ${i}, after ${names[at]})`}: ${names.join(", ")}`);
    at = i;
  }
  const ringless = order.filter((o) => !o.ring).map((o) => o.name);
  assert.deepEqual(ringless, [], `focused without a visible focus ring: ${ringless.join(", ")}`);
  const unseen = order.filter((o) => !o.visible).map((o) => o.name);
  assert.deepEqual(unseen, [], `focused but not on screen (zero size): ${unseen.join(", ")}`);

  // The lesson menu by keyboard: Enter on its summary opens it, Tab goes to the first lesson,
  // Enter opens that lesson.
  await page.focus("#lesson-menu summary");
  await page.keyboard.press("Enter");
  assert.equal(await page.evaluate(() => document.getElementById("lesson-menu").open), true);
  await page.keyboard.press("Tab");
  const first = await focused(page);
  assert.match(first.name, /^lesson:/, `after the open menu's summary, Tab went to ${first.name}`);
  assert.ok(first.ring, "the lesson link shows no focus ring");
  await page.keyboard.press("Enter");
  await page.waitForFunction(() => !document.getElementById("lesson").hidden, null, { timeout: 10_000 });
  assert.equal(new URL(page.url()).searchParams.get("lesson"), first.name.slice("lesson:".length));
  await waitDone(page);

  // Explore by keyboard: Space toggles it, and an edit typed into a field re-runs.
  await page.focus("#explore");
  await page.keyboard.press("Space");
  assert.equal(await page.isChecked("#explore"), true);
  assert.deepEqual(errors, []);
  await close();
});
