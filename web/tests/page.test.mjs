// End-to-end tests of the teaching page in headless Chromium (Debian's, via playwright-core).
// Needs the bundle in web/pkg/ and node_modules/; run with `npm test` in web/ or
// `node --test web/tests/` from the repository root. The native comparison uses $CDCR_BIN,
// else a built cdcr under target*/release, else `cargo run --release`.
import { test } from "node:test";
import assert from "node:assert/strict";
import { pageSetUp, openPage, waitDone, nativeRun as nativeMetrics } from "./setup.mjs";

const env = pageSetUp();

// A fresh page at `query`, with its console errors collected, once the page is ready; the
// advanced parameters (folded by group) are unfolded so that the tests can fill them.
const open = (query = "", { folded = false } = {}) => openPage(env.browser, env.server.url + query, {
  context: { viewport: { width: 1400, height: 1300 } },
  ready: ["idle", "running", "done", "error"],
  unfold: !folded,
});

// The metrics table as {controller: {metric: raw number}}.
const metricsOf = (page) => page.evaluate(() => {
  const out = {};
  for (const td of document.querySelectorAll("#metrics td[data-metric]")) {
    (out[td.dataset.controller] ??= {})[td.dataset.metric] = td.dataset.value === "" ? null : Number(td.dataset.value);
  }
  return out;
});

test("the page loads with no console errors", async () => {
  const { page, errors, close } = await open();
  assert.equal(await page.evaluate(() => document.body.dataset.state), "idle");
  assert.equal(await page.locator("[role=alert]").isHidden(), true);
  await page.waitForTimeout(500);
  assert.deepEqual(errors, []);
  await close();
});

// Takes a screenshot of the 3D view and decodes it in the page, as window.viewPixels
// (an ImageData: what is on screen, whichever context drew it).
async function screenshotView(page) {
  const png = (await page.locator("#view").screenshot()).toString("base64");
  await page.evaluate(async (data) => {
    const image = new Image();
    image.src = `data:image/png;base64,${data}`;
    await image.decode();
    const canvas = new OffscreenCanvas(image.width, image.height);
    const ctx = canvas.getContext("2d");
    ctx.drawImage(image, 0, 0);
    window.viewPixels = ctx.getImageData(0, 0, image.width, image.height);
  }, png);
}

test("the 3D canvas is not blank", async () => {
  const { page, close } = await open();
  await page.waitForTimeout(300);
  await screenshotView(page);
  // The screenshot's distinct colours.
  const colours = await page.evaluate(() => {
    const pixels = window.viewPixels.data;
    const seen = new Set();
    for (let i = 0; i < pixels.length; i += 4) seen.add((pixels[i] << 16) | (pixels[i + 1] << 8) | pixels[i + 2]);
    return seen.size;
  });
  assert.ok(colours > 20, `only ${colours} colours in the 3D view`);
  await close();
});

// How much of the 9×9 square around each CSS pixel in `spots` of the 3D view (a screenshot)
// is robot: a channel at least 90 away from the background's.
async function robotShare(page, spots) {
  await screenshotView(page);
  return page.evaluate((spots) => {
    const { width, data } = window.viewPixels;
    const bg = [0xf4, 0xf6, 0xfa];
    return spots.map(([x, y]) => {
      let robot = 0;
      for (let dy = -4; dy <= 4; dy++) {
        for (let dx = -4; dx <= 4; dx++) {
          const i = 4 * ((Math.round(y) + dy) * width + Math.round(x) + dx);
          if (Math.max(...[0, 1, 2].map((c) => Math.abs(data[i + c] - bg[c]))) >= 90) robot++;
        }
      }
      return robot / 81;
    });
  }, spots);
}

// Poses the view's robot at (θ, α) and returns where the camera projects the centres of its
// backbone at arc fractions 0.5 and 0.75 (CSS pixels of the view), once a frame has drawn it.
async function poseAndProject(page, theta, alpha) {
  return page.evaluate(async ([theta, alpha]) => {
    const view = window.cdcr.view;
    const robot = view.robots[0];
    robot.pose(theta, alpha);
    view.dirty = true;
    await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
    const p = robot.backbone.geometry.attributes.position.array;
    const { arcPoints, sides } = robot.shape;
    return [0.5, 0.75].map((s) => {
      const k = Math.round(s * (arcPoints - 1));
      const c = view.camera.position.clone().set(0, 0, 0);
      for (let j = 0; j < sides; j++) c.x += p[3 * (k * sides + j)] / sides, c.y += p[3 * (k * sides + j) + 1] / sides, c.z += p[3 * (k * sides + j) + 2] / sides;
      c.project(view.camera);
      return [((c.x + 1) / 2) * view.canvas.clientWidth, ((1 - c.y) / 2) * view.canvas.clientHeight];
    });
  }, [theta, alpha]);
}

test("both drawings of the 3D view (2-D canvas and WebGL) put the robot where the camera projects it", async () => {
  const { page, errors, close } = await open();
  // Headless Chromium renders WebGL in software, so the page starts with the 2-D canvas.
  assert.equal(await page.getAttribute("#view", "data-drawing"), "2d");
  assert.equal(await page.inputValue("#drawing"), "2d");
  for (const drawing of ["2d", "webgl", "2d"]) {
    await page.selectOption("#drawing", drawing);
    assert.equal(await page.getAttribute("#view", "data-drawing"), drawing);
    const here = await poseAndProject(page, 0.9, 0.6);
    const there = await poseAndProject(page, 0.9, 0.6 + Math.PI); // bent the other way
    const atThere = await robotShare(page, there);
    await poseAndProject(page, 0.9, 0.6);
    const atHere = await robotShare(page, here);
    const atThereNow = await robotShare(page, there);
    for (const share of atHere) assert.ok(share >= 0.3, `${drawing}: the robot covers only ${share} of the spot it is projected to`);
    for (const share of atThere) assert.ok(share >= 0.3, `${drawing}: bent the other way, the robot covers only ${share} of its spot`);
    for (const share of atThereNow) assert.ok(share <= 0.1, `${drawing}: ${share} of the other pose's spot is still robot`);
  }
  assert.deepEqual(errors, []);
  await close();
});

test("circle, qpso-mpc, ideal, seed 0 gives the native CLI's mean error", async () => {
  const native = nativeMetrics(["--task", "circle", "--controller", "qpso-mpc", "--plant", "ideal", "--seed", "0"]);
  const { page, errors, close } = await open();
  await page.selectOption("#task", "circle");
  await page.selectOption("#plant", "ideal");
  await page.fill("#seed", "0");
  await page.click("#run");
  await waitDone(page);
  const metrics = await metricsOf(page);
  assert.deepEqual(Object.keys(metrics), ["qpso-mpc"]);
  const web = metrics["qpso-mpc"];
  assert.ok(Math.abs(web.mean_error_cm - native.mean_error_cm) <= 1e-9, `${web.mean_error_cm} vs ${native.mean_error_cm}`);
  assert.ok(Math.abs(web.max_error_cm - native.max_error_cm) <= 1e-9);
  const shown = await page.textContent('[data-metric="mean_error_cm"][data-controller="qpso-mpc"]');
  // Three significant figures (one controller: nothing to tell apart below that).
  assert.equal(shown, String(Number(native.mean_error_cm.toPrecision(3))));
  const digest = await page.evaluate(() => window.cdcr.runs[0].digest);
  assert.equal(digest, native.digest);
  assert.deepEqual(errors, []);
  await close();
});

test("a Share URL opened in a fresh page shows identical metrics", async () => {
  const first = await open();
  await first.page.selectOption("#task", "cardioid");
  await first.page.selectOption("#plant", "lab");
  await first.page.fill("#seed", "3");
  await first.page.fill("#particles", "30");
  await first.page.check('input[name=controller][value="mpc"]');
  await first.page.click("#run");
  await waitDone(first.page);
  // Everything but the solver times, which differ from run to run.
  const tracking = async (page) => {
    const m = await metricsOf(page);
    for (const c of Object.values(m)) delete c.solver_time_median_us;
    return { m, digests: await page.evaluate(() => window.cdcr.runs.map((r) => r.digest)) };
  };
  const expected = await tracking(first.page);
  await first.page.click("#share");
  const url = await first.page.inputValue("#share-url");
  assert.match(url, /\?v=3&task=cardioid&controller=qpso-mpc&plant=lab&seed=3.*&compare=mpc$/);
  await first.close();

  const second = await open(url.slice(url.indexOf("?")));
  await waitDone(second.page);
  assert.deepEqual(await tracking(second.page), expected);
  assert.equal(await second.page.inputValue("#particles"), "30");
  assert.equal(await second.page.locator("[role=alert]").isHidden(), true);
  assert.deepEqual(second.errors, []);
  await second.close();
});

test("a corrupted URL shows an alert and falls back to defaults", async () => {
  const { page, close } = await open("?v=1&controller.solver.particles=99999999");
  const alert = page.locator("[role=alert]");
  assert.equal(await alert.isVisible(), true);
  assert.match(await alert.textContent(), /could not be read.*particles/);
  assert.equal(await page.inputValue("#task"), "circle");
  assert.equal(await page.inputValue("#particles"), "50");
  assert.equal(await page.evaluate(() => document.body.dataset.state), "idle");
  await close();
  // A hostile compare list and a page-level limit are refused too.
  const other = await open("?v=1&task=circle&controller=qpso-mpc&plant=ideal&seed=0&compare=<script>");
  assert.match(await other.page.locator("[role=alert]").textContent(), /could not be read/);
  await other.close();
});

test("absurd settings are refused beside the field before running", async () => {
  const { page, close } = await open();
  await page.fill("#particles", "2000");
  await page.fill("#iterations", "100");
  await page.click("#run");
  assert.match(await page.textContent("#err-particles"), /per step/);
  await page.fill("#particles", "2.5");
  await page.click("#run");
  assert.match(await page.textContent("#err-particles"), /whole number/);
  assert.equal(await page.evaluate(() => document.body.dataset.state), "idle");
  await close();
});

// For every field of the form, a value the page's own reading lets through (a number, a whole
// number where one is needed) and the core refuses, with the JSON path the core names.
const REFUSED = [
  ["seed", "9007199254740992", "seed"],
  ["prediction", "0", "controller.horizon.prediction"],
  ["control", "0", "controller.horizon.control"],
  ["particles", "0", "controller.solver.particles"],
  ["iterations", "0", "controller.solver.iterations"],
  ["period", "2", "period"],
  ["swarm_seed", "9007199254740992", "swarm_seed"],
  ["eta_start", "5", "controller.solver.eta_start"],
  ["eta_end", "-1", "controller.solver.eta_end"],
  ["w_angle", "-1", "controller.weights.state.3"],
  ["w_position", "-1", "controller.weights.state.0"],
  ["w_increment", "0", "controller.weights.increment.0"],
  ["w_slack", "0", "controller.weights.slack"],
  ["cable_speed_max", "1e5", "controller.bounds.cable_speed_max"],
  ["theta_dot_max", "2000", "controller.bounds.control_min.0"],
  ["alpha_dot_max", "-1", "controller.bounds.control_min.1"],
  ["increment_max", "0", "controller.bounds.increment_max.0"],
  ["theta_max", "2e6", "controller.bounds.state_max.3"],
  ["output_speed", "1e6", "plant.servo.output_speed"],
  ["plant_seed", "9007199254740992", "plant_seed"],
  ["time_constant", "11", "plant.servo.time_constant"],
  ["backlash", "6", "plant.cable.backlash"],
  ["orientation_noise", "60", "plant.imu.orientation_noise"],
  ["mismatch_length", "0.9", "plant.mismatch.length"],
  ["mismatch_radius", "-0.9", "plant.mismatch.routing_radius"],
];

test("a core error lands beside the field its JSON path names, for every field of the form", async () => {
  const { page, errors, close } = await open();
  await page.waitForFunction(() => document.body.dataset.state !== "running");
  // Every field of the form is in the list (so a new field needs a case here).
  const fields = await page.evaluate(() => [...document.querySelectorAll(".field-error")].map((e) => e.id.slice(4)).filter((id) => id !== "controllers"));
  assert.deepEqual([...fields].sort(), REFUSED.map(([id]) => id).sort());
  for (const [id, value, path] of REFUSED) {
    const before = await page.inputValue(`#${id}`);
    // As typed: the number box's own constraints (min, max, step) do not stop it.
    await page.fill(`#${id}`, value);
    await page.click("#run");
    assert.equal(await page.evaluate(() => document.body.dataset.state), "idle", `${id} = ${value} ran`);
    const problem = await page.evaluate(() => window.cdcr.problem);
    assert.equal(problem?.path, path, `${id} = ${value}: ${JSON.stringify(problem)}`);
    // The core's reason, beside that field and no other.
    const shown = await page.evaluate(() => Object.fromEntries([...document.querySelectorAll(".field-error")].map((e) => [e.id.slice(4), e.textContent])));
    assert.ok(shown[id].includes(problem.reason), `${id}: '${shown[id]}' lacks '${problem.reason}'`);
    assert.ok(shown[id].includes(path), `${id}: '${shown[id]}' lacks '${path}'`);
    for (const [other, text] of Object.entries(shown)) if (other !== id) assert.equal(text, "", `${id} = ${value}: a message beside ${other}`);
    assert.equal(await page.getAttribute(`#${id}`, "aria-invalid"), "true");
    // Run is refused, the summary beside it names the field.
    assert.equal(await page.locator("#run-problems").isVisible(), true);
    assert.match(await page.textContent("#run-problems"), /Not run/);
    assert.ok((await page.textContent("[role=alert]")).includes(problem.message));
    await page.fill(`#${id}`, before);
  }
  // Back to the defaults, it runs.
  await page.click("#run");
  await waitDone(page);
  assert.equal(await page.locator("#run-problems").isHidden(), true);
  assert.deepEqual(errors, []);
  await close();
});

test("the page stays responsive during a long run", async () => {
  const { page, close } = await open();
  await page.selectOption("#task", "spiral");
  await page.selectOption("#plant", "lab");
  await page.fill("#iterations", "200"); // a few seconds of work for the four swarms
  for (const c of ["pso-mpc", "mpc", "qpso-nmpc"]) await page.check(`input[name=controller][value="${c}"]`);
  const box = await page.locator("#reset-view").boundingBox();
  // The page's longest gap between 10 ms timer ticks during the run.
  await page.evaluate(() => {
    window.gap = 0;
    let last = performance.now();
    window.ticker = setInterval(() => { const now = performance.now(); window.gap = Math.max(window.gap, now - last); last = now; }, 10);
  });
  await page.click("#run");
  await page.waitForFunction(() => document.body.dataset.state === "running" && document.getElementById("progress").value > 0);
  const latencies = [];
  for (let i = 0; i < 5; i++) {
    // Both times on the page's clock: before the click is sent, and when its handler ran. The
    // click is a real mouse event at the button (no actionability waits).
    const sent = await page.evaluate(() => performance.now());
    await page.mouse.click(box.x + box.width / 2, box.y + box.height / 2);
    const handled = await page.evaluate(() => window.cdcr.clicks.at(-1));
    latencies.push(handled - sent);
  }
  const [state, gap] = await page.evaluate(() => [document.body.dataset.state, window.gap]);
  assert.equal(state, "running", "the run ended before the clicks were measured");
  const worst = Math.max(...latencies);
  assert.ok(worst < 200, `a click took ${worst.toFixed(1)} ms (${latencies.map((l) => l.toFixed(1)).join(", ")})`);
  // The longest timer gap is reported, not asserted: on a 2-core machine the worker, the GPU
  // process and the page share the cores and software WebGL frames alone take ~100 ms.
  console.log(`click latencies ${latencies.map((l) => l.toFixed(1)).join(", ")} ms; longest main-thread gap ${gap.toFixed(1)} ms`);
  await page.click("#reset");
  await close();
});

test("η end and |Δw|max survive a Share URL; a bad η end is refused beside its field", async () => {
  const first = await open();
  // The defaults come from the preset.
  assert.equal(await first.page.inputValue("#eta_end"), "0.5");
  assert.equal(await first.page.inputValue("#increment_max"), "0.5");
  await first.page.selectOption("#plant", "lab");
  assert.equal(await first.page.inputValue("#orientation_noise"), "0.5");
  assert.equal(await first.page.inputValue("#output_speed"), "200");
  assert.equal(await first.page.inputValue("#cable_speed_max"), "20.9439510239");
  await first.page.fill("#eta_end", "0.3");
  await first.page.fill("#increment_max", "0.4");
  await first.page.click("#run");
  await waitDone(first.page);
  const config = await first.page.evaluate(() => window.cdcr.configs[0]);
  assert.equal(config.controller.solver.eta_end, 0.3);
  assert.deepEqual(config.controller.bounds.increment_max, [0.4, 0.4]);
  assert.equal(config.plant.servo.output_speed, 200);
  assert.equal(config.plant.servo.motor_speed, null);
  const expected = await metricsOf(first.page);
  const digests = await first.page.evaluate(() => window.cdcr.runs.map((r) => r.digest));
  await first.page.click("#share");
  const url = await first.page.inputValue("#share-url");
  await first.close();

  const second = await open(url.slice(url.indexOf("?")));
  await waitDone(second.page);
  assert.equal(await second.page.inputValue("#eta_end"), "0.3");
  assert.equal(await second.page.inputValue("#increment_max"), "0.4");
  assert.equal(await second.page.inputValue("#plant"), "lab");
  const got = await metricsOf(second.page);
  for (const m of [got, expected]) for (const c of Object.values(m)) delete c.solver_time_median_us;
  assert.deepEqual(got, expected);
  assert.deepEqual(await second.page.evaluate(() => window.cdcr.runs.map((r) => r.digest)), digests);
  // Re-running from the form (not the shared config) gives the same run.
  await second.page.fill("#seed", "0");
  await second.page.click("#run");
  await waitDone(second.page);
  assert.deepEqual(await second.page.evaluate(() => window.cdcr.runs.map((r) => r.digest)), digests);

  await second.page.fill("#eta_end", "5");
  await second.page.click("#run");
  assert.match(await second.page.textContent("#err-eta_end"), /between/);
  // A value the page lets through but the core refuses: the core's message, beside the field.
  await second.page.fill("#eta_end", "0.3");
  await second.page.fill("#w_increment", "0");
  await second.page.click("#run");
  assert.match(await second.page.textContent("#err-w_increment"), /weights\.increment/);
  assert.equal(await second.page.locator("[role=alert]").isVisible(), true);
  assert.equal(await second.page.evaluate(() => document.body.dataset.state), "done");
  assert.deepEqual(second.errors, []);
  await second.close();
});

test("the swarm view draws the particles of the step shown", async () => {
  const { page, errors, close } = await open();
  await page.fill("#particles", "30");
  await page.fill("#iterations", "20");
  await page.check('input[name=controller][value="pso-mpc"]');
  await page.click("#run");
  await waitDone(page);
  if ((await page.textContent("#replay")) === "Stop") await page.click("#replay");
  await page.locator("#replay-pos").fill("10");
  const shown = (controller) => page.waitForFunction((c) => {
    const d = document.getElementById("swarm").dataset;
    return d.controller === c && d.step === "10" && d.generation !== undefined;
  }, controller, { timeout: 20_000 });
  // Pixels of the particles' colour (blue for qpso-mpc, red for pso-mpc) on the canvas, with
  // the initial scatter drawn (later generations may sit on top of one another).
  const dots = (colour) => page.evaluate((colour) => {
    window.cdcr.swarm.draw(0);
    const c = document.getElementById("swarm");
    const px = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
    let count = 0;
    for (let i = 0; i < px.length; i += 4) {
      if (colour === "blue" ? px[i + 2] - px[i] > 80 : px[i] - px[i + 2] > 80) count++;
    }
    return count;
  }, colour);

  await shown("qpso-mpc");
  const data = await page.evaluate(() => ({ ...document.getElementById("swarm").dataset }));
  assert.equal(data.particles, "30");
  assert.equal(data.generations, "21");
  assert.equal(data.drawn, "30");
  assert.ok(await dots("blue") > 100, "no particles on the swarm canvas");
  // The swarm is the one of step 10 of the run: its best is the step's solution.
  const [best, logged] = await page.evaluate(() => [window.cdcr.swarm.trace.trace.leaderCost.at(-1), window.cdcr.runs[0].columns.cost[10]]);
  assert.ok(Math.abs(best - logged) <= 1e-9 * Math.max(1, Math.abs(logged)), `${best} vs ${logged}`);
  assert.match(await page.textContent("#swarm-status"), /qpso-mpc, step 10 .*generation \d+ of 20/);

  await page.selectOption("#swarm-controller", "pso-mpc");
  await shown("pso-mpc");
  assert.equal(await page.evaluate(() => document.getElementById("swarm").dataset.particles), "30");
  assert.ok(await dots("red") > 100, "no PSO particles on the swarm canvas");
  assert.deepEqual(errors, []);
  await close();
});
