// Measures the teaching page on localhost (not a test): time to interactive, from navigation
// start until the wasm is initialised, the worker is ready and Run is enabled; and the frame
// intervals of the 3D replay of a circle run with qpso-mpc, pso-mpc and mpc
// (requestAnimationFrame callbacks over ~3 s of replay at 0.25× so it does not end first):
// mean frame rate, median, 99th percentile and longest interval, and how many exceed 20 ms.
// Each run loads a fresh page per drawing of the 3D view ("2d" and "webgl", or the one given
// by --drawing) and then measures the floor: a page that only moves a square each frame, the
// best this browser on this machine can do; and the machine itself: how often a process that
// does nothing but read the clock for 3 s loses its CPU for longer than a frame (16.7 ms),
// which drops a frame of any animation. Side by side in one run, so that the machine's noise
// touches all alike. Prints a JSON line per page, then (with several runs) a summary of
// each figure as [min, median, max] per page. The machine's load average is printed beside the
// figures, and (on Linux) the CPU time that all of Chromium's processes spent per frame, which
// other load changes little.
//
// --cold instead measures the weight of a cold load: N loads (--runs, default 5) of the page as
// it is ("after") and, alternately, as it was before it was made light ("before": index.html's
// import map onto node_modules/'s unminified three and uPlot, every file served as it is, with
// no compression and no cache headers: serve({ plain: true })), each in a fresh browser context
// (an empty cache), until the page's readiness mark (window.cdcr.readyAt, Run enabled). For each
// load: the bytes transferred (response headers and bodies as they came over the network, the
// worker's requests included), the requests, how many times the wasm's body was sent and how
// many of its requests were answered 304, and time to interactive; then per page the bytes and
// time to interactive as median and p95 (nearest rank) with [min, max]. --throttle MBIT adds a
// link of MBIT Mbit/s each way with 10 ms of latency (DevTools' network emulation, which holds
// back the page's requests and, through Chromium's network service, its worker's).
// `node web/tests/measure.mjs [--runs N] [--drawing 2d|webgl] [--uncapped] [screenshot.png]`
// `node web/tests/measure.mjs --cold [--runs N] [--throttle MBIT]`
// --explore instead measures explore mode: the latency from an edit of a weight to the redrawn
// plots and table (explore-latency.mjs), 15 edits per experiment, as median and p95, each
// experiment on one worker and on as many as the machine has cores, side by side.
// `node web/tests/measure.mjs --explore`
import { readdirSync, readFileSync } from "node:fs";
import { availableParallelism, loadavg } from "node:os";
import { launchChromium } from "./chromium.mjs";
import { serve } from "./serve.mjs";
import { EXPLORE_CASES, exploreLatencies } from "./explore-latency.mjs";

const args = process.argv.slice(2);
const cold = args.includes("--cold");
if (cold) args.splice(args.indexOf("--cold"), 1);
const throttleAt = args.indexOf("--throttle");
const throttleMbit = throttleAt >= 0 ? Number(args.splice(throttleAt, 2)[1]) : null;
const runsAt = args.indexOf("--runs");
const runs = runsAt >= 0 ? Number(args.splice(runsAt, 2)[1]) : cold ? 5 : 1;
// --uncapped: Chromium without its 60 Hz frame limit (--disable-frame-rate-limit), so that the
// frame rate says how many frames a second the page could draw: its headroom over 60.
const uncapped = args.includes("--uncapped");
if (uncapped) args.splice(args.indexOf("--uncapped"), 1);
const drawingAt = args.indexOf("--drawing");
const drawings = drawingAt >= 0 ? [args.splice(drawingAt, 2)[1]] : ["2d", "webgl"];
const shot = args[0];
const LONG_MS = 20;

// The q-quantile of sorted numbers (nearest rank).
const quantile = (sorted, q) => sorted[Math.min(sorted.length - 1, Math.max(0, Math.ceil(q * sorted.length) - 1))];
const round = (x, digits = 1) => Number(x.toFixed(digits));

// CPU time (ms, user + system) of the descendants of process `root` (for this script:
// Chromium's processes), from /proc; null where there is no /proc.
function descendantsCpuMs(root = process.pid) {
  try {
    const stats = readdirSync("/proc").filter((d) => /^\d+$/.test(d)).map((pid) => {
      try {
        const text = readFileSync(`/proc/${pid}/stat`, "utf8");
        const fields = text.slice(text.lastIndexOf(")") + 2).split(" ");
        return { pid: Number(pid), ppid: Number(fields[1]), ticks: Number(fields[11]) + Number(fields[12]) };
      } catch {
        return null; // exited meanwhile
      }
    }).filter(Boolean);
    const tree = new Set([root]);
    for (let grew = true; grew;) {
      grew = false;
      for (const s of stats) if (!tree.has(s.pid) && tree.has(s.ppid)) { tree.add(s.pid); grew = true; }
    }
    const ticks = stats.filter((s) => s.pid !== root && tree.has(s.pid)).reduce((sum, s) => sum + s.ticks, 0);
    return (ticks * 1000) / 100; // USER_HZ is 100 on Linux
  } catch {
    return null;
  }
}

// The frame intervals of ~3 s of requestAnimationFrame callbacks in `page`.
const frameGaps = (page) => page.evaluate(() => new Promise((resolve) => {
  const gaps = [];
  let start = null;
  let last = null;
  const tick = (now) => {
    if (start === null) start = now;
    else gaps.push(now - last);
    last = now;
    if (now - start < 3000) requestAnimationFrame(tick);
    else resolve({ gaps, seconds: (now - start) / 1000 });
  };
  requestAnimationFrame(tick);
}));

// The frame figures of `gaps` over `seconds`, with Chromium's CPU time per frame.
function frameFigures({ gaps, seconds }, cpuMs) {
  const sorted = [...gaps].sort((a, b) => a - b);
  return {
    frames: sorted.length,
    seconds: round(seconds, 3),
    fps_mean: round(sorted.length / seconds, 2),
    frame_p50_ms: round(quantile(sorted, 0.5)),
    frame_p99_ms: round(quantile(sorted, 0.99)),
    frame_max_ms: round(sorted.at(-1)),
    [`frames_over_${LONG_MS}ms`]: sorted.filter((g) => g > LONG_MS).length,
    chromium_cpu_ms_per_frame: cpuMs === null ? null : round(cpuMs / (sorted.length + 1), 2),
  };
}

// The floor: a page that moves a square by a pixel each frame and does nothing else.
async function measureFloor(browser) {
  const context = await browser.newContext({ viewport: { width: 1400, height: 1300 } });
  try {
    const page = await context.newPage();
    await page.setContent(`<div id="d" style="width:100px;height:100px;background:#1f77b4"></div><script>
      let x = 0; const d = document.getElementById("d");
      const move = () => { d.style.transform = "translateX(" + (x++ % 600) + "px)"; requestAnimationFrame(move); };
      requestAnimationFrame(move);</script>`);
    await page.waitForTimeout(500);
    const load = loadavg()[0];
    const cpuBefore = descendantsCpuMs();
    const replay = await frameGaps(page);
    const cpuAfter = descendantsCpuMs();
    return { page: "floor", ...frameFigures(replay, cpuBefore === null ? null : cpuAfter - cpuBefore), load_average: [round(load, 2), round(loadavg()[0], 2)] };
  } finally {
    await context.close();
  }
}

// The machine: 3 s of reading the clock in a loop (with the browser idle between pages); every
// gap longer than a frame is time this process was not running.
function measureMachine() {
  const gaps = [];
  const start = performance.now();
  let last = start;
  while (last - start < 3000) {
    const now = performance.now();
    if (now - last > 2) gaps.push(now - last);
    last = now;
  }
  return {
    page: "machine (clock loop)",
    seconds: round((last - start) / 1000, 3),
    stalls_over_16_7ms: gaps.filter((g) => g > 1000 / 60).length,
    [`stalls_over_${LONG_MS}ms`]: gaps.filter((g) => g > LONG_MS).length,
    stall_max_ms: round(Math.max(0, ...gaps)),
  };
}

async function measure(browser, server, drawing, last) {
  const context = await browser.newContext({ viewport: { width: 1400, height: 1300 } });
  try {
    const page = await context.newPage();
    await page.goto(server.url);
    await page.waitForFunction(() => Number.isFinite(window.cdcr?.readyAt) && !document.getElementById("run").disabled, null, { timeout: 60_000 });
    const tti = await page.evaluate(() => ({
      tti_ms: window.cdcr.readyAt,
      dom_content_loaded_ms: performance.getEntriesByType("navigation")[0].domContentLoadedEventEnd,
    }));

    // The page starts with its default drawing (the 2-D canvas in software WebGL); time to
    // interactive is that drawing's only, so it is not given for the other.
    const loadedWith = await page.getAttribute("#view", "data-drawing");
    await page.selectOption("#drawing", drawing);
    await page.selectOption("#task", "circle");
    for (const c of ["pso-mpc", "mpc"]) await page.check(`input[name=controller][value="${c}"]`);
    const runStart = Date.now();
    await page.click("#run");
    await page.waitForFunction(() => ["done", "error"].includes(document.body.dataset.state), null, { timeout: 120_000 });
    const runMs = Date.now() - runStart;
    // Stop the automatic replay, then replay slowly and time the frames.
    if ((await page.textContent("#replay")) === "Stop") await page.click("#replay");
    await page.selectOption("#replay-speed", "0.25");
    const load = loadavg()[0];
    const cpuBefore = descendantsCpuMs();
    await page.click("#replay");
    const replay = await frameGaps(page);
    const cpuAfter = descendantsCpuMs();
    const stillReplaying = (await page.textContent("#replay")) === "Stop";
    if (last && shot) await page.screenshot({ path: shot, fullPage: true });
    return {
      page: `cdcr (${await page.getAttribute("#view", "data-drawing")})`,
      tti_ms: loadedWith === drawing ? round(tti.tti_ms) : undefined,
      dom_content_loaded_ms: loadedWith === drawing ? round(tti.dom_content_loaded_ms) : undefined,
      run_ms: runMs,
      controllers: await page.evaluate(() => window.cdcr.runs.map((r) => r.controller)),
      ...frameFigures(replay, cpuBefore === null ? null : cpuAfter - cpuBefore),
      still_replaying: stillReplaying,
      load_average: [round(load, 2), round(loadavg()[0], 2)],
    };
  } finally {
    await context.close();
  }
}

// index.html as it was before the page was made light: [now, then]. (Its modules are today's
// src/, unbundled: the same code, as the browser loaded it then.)
const BEFORE = [
  ['<script type="module" src="./dist/page.js"></script>', '<script type="module" src="./src/main.js"></script>'],

  ['href="./dist/uPlot.min.css"', 'href="./node_modules/uplot/dist/uPlot.min.css"'],
  ['"three": "./dist/three.module.min.js"', '"three": "./node_modules/three/build/three.module.js"'],
  ['"three/addons/": "./dist/three/addons/"', '"three/addons/": "./node_modules/three/examples/jsm/"'],
  ['"uplot": "./dist/uPlot.esm.min.js"', '"uplot": "./node_modules/uplot/dist/uPlot.esm.js"'],
];

// One cold load from `server` (index.html rewritten to BEFORE if `before`), to the readiness mark.
async function coldLoad(browser, server, before) {
  const context = await browser.newContext({ viewport: { width: 1400, height: 1300 } });
  try {
    if (before) {
      await context.route(server.url, async (route) => {
        if (route.request().resourceType() !== "document") return route.continue(); // the Rig panel's HEAD
        const response = await route.fetch();
        let html = await response.text();
        for (const [now, then] of BEFORE) {
          if (!html.includes(now)) throw new Error(`index.html has no ${now}: update BEFORE in measure.mjs`);
          html = html.replace(now, then);
        }
        await route.fulfill({ response, body: html });
      });
    }
    const page = await context.newPage();
    if (throttleMbit) {
      const cdp = await context.newCDPSession(page);
      const bytesPerSecond = (throttleMbit * 1e6) / 8;
      await cdp.send("Network.emulateNetworkConditions", { offline: false, latency: 10, downloadThroughput: bytesPerSecond, uploadThroughput: bytesPerSecond });
    }
    const sizes = [];
    page.on("requestfinished", (request) => sizes.push(request.sizes().then((s) => s.responseHeadersSize + s.responseBodySize)));
    const first = server.requests.length;
    const load = loadavg()[0];
    await page.goto(server.url);
    await page.waitForFunction(() => Number.isFinite(window.cdcr?.readyAt) && !document.getElementById("run").disabled, null, { timeout: 60_000 });
    const tti = await page.evaluate(() => ({
      tti_ms: window.cdcr.readyAt,
      dom_content_loaded_ms: performance.getEntriesByType("navigation")[0].domContentLoadedEventEnd,
    }));
    await page.waitForTimeout(300); // the last requestfinished events
    const wasm = server.requests.slice(first).filter((r) => r.path.split("?")[0].endsWith(".wasm"));
    return {
      page: before ? "before" : "after",
      ...(throttleMbit ? { link_mbit: throttleMbit } : {}),
      transferred_bytes: (await Promise.all(sizes)).reduce((a, b) => a + b, 0),
      requests: sizes.length,
      wasm_bodies_sent: wasm.filter((r) => r.status === 200).length,
      wasm_not_modified: wasm.filter((r) => r.status === 304).length,
      tti_ms: round(tti.tti_ms),
      dom_content_loaded_ms: round(tti.dom_content_loaded_ms),
      load_average: [round(load, 2), round(loadavg()[0], 2)],
    };
  } finally {
    await context.close();
  }
}

if (args.includes("--explore")) {
  const server = await serve();
  const browser = await launchChromium();
  try {
    // Side by side: the page's experiments on one worker, then on as many as the machine's
    // cores (the page's default), case by case.
    const measured = [];
    for (const c of EXPLORE_CASES) {
      for (const cores of [1, availableParallelism()]) {
        measured.push(...(await exploreLatencies(browser, server.url, { cases: [c], cores })));
      }
    }
    for (const { name, latencies, workers } of measured) {
      const v = [...latencies].sort((a, b) => a - b);
      console.log(JSON.stringify({
        explore: name, workers, edits: v.length, median_ms: round(quantile(v, 0.5)), p95_ms: round(quantile(v, 0.95)),
        min_ms: round(v[0]), max_ms: round(v.at(-1)), load_average: loadavg().slice(0, 2).map((x) => round(x, 2)),
      }));
    }
  } finally {
    await browser.close();
    await server.close();
  }
  process.exit(0);
}

if (cold) {
  const servers = { before: await serve({ plain: true }), after: await serve() };
  const browser = await launchChromium();
  try {
    const results = [];
    for (let i = 0; i < runs; i++) {
      // Alternately first, so that neither always meets a warmer machine.
      for (const name of i % 2 ? ["after", "before"] : ["before", "after"]) {
        const r = await coldLoad(browser, servers[name], name === "before");
        results.push(r);
        console.log(JSON.stringify(r));
      }
    }
    for (const name of ["before", "after"]) {
      const mine = results.filter((r) => r.page === name);
      const summary = { page: name, loads: mine.length };
      for (const key of ["transferred_bytes", "requests", "wasm_bodies_sent", "wasm_not_modified", "tti_ms", "dom_content_loaded_ms"]) {
        const v = mine.map((r) => r[key]).sort((a, b) => a - b);
        summary[key] = { median: quantile(v, 0.5), p95: quantile(v, 0.95), min: v[0], max: v.at(-1) };
      }
      console.log(JSON.stringify({ summary }));
    }
  } finally {
    await browser.close();
    await servers.before.close();
    await servers.after.close();
  }
  process.exit(0);
}

const server = await serve();
const browser = await launchChromium(uncapped ? ["--disable-frame-rate-limit"] : []);
try {
  const results = [];
  for (let i = 0; i < runs; i++) {
    for (const [j, drawing] of drawings.entries()) {
      const r = await measure(browser, server, drawing, i === runs - 1 && j === 0);
      results.push(r);
      console.log(JSON.stringify(r));
    }
    const floor = await measureFloor(browser);
    results.push(floor);
    console.log(JSON.stringify(floor));
    const machine = measureMachine();
    results.push(machine);
    console.log(JSON.stringify(machine));
  }
  if (runs > 1) {
    for (const name of [...new Set(results.map((r) => r.page))]) {
      const mine = results.filter((r) => r.page === name);
      const summary = { page: name, runs: mine.length };
      for (const key of ["tti_ms", "fps_mean", "frame_p99_ms", "frame_max_ms", `frames_over_${LONG_MS}ms`, "chromium_cpu_ms_per_frame", "stalls_over_16_7ms", `stalls_over_${LONG_MS}ms`, "stall_max_ms"]) {
        const v = mine.map((r) => r[key]).filter((x) => x !== undefined).sort((a, b) => a - b);
        if (v.length) summary[key] = [v[0], v[Math.floor((v.length - 1) / 2)], v.at(-1)];
      }
      console.log(JSON.stringify({ summary }));
    }
  }
} finally {
  await browser.close();
  await server.close();
}
