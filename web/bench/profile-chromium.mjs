// Where the core's time goes in Chromium: V8's sampling profiler (DevTools protocol) over five
// spiral runs of one controller, printing each WebAssembly function's share of the samples
// (self time), largest first. Function names need a build that keeps the name section:
// scripts/profile-wasm.sh builds one (web/pkg-named/, git-ignored) and runs this.
// `node web/bench/profile-chromium.mjs [CONTROLLER] [PKG] [PLANT] [RUNS]` (qpso-mpc, pkg-named,
// ideal, 5).
import { launchChromium } from "../tests/chromium.mjs";
import { serve } from "../tests/serve.mjs";

const [controller = "qpso-mpc", pkg = "pkg-named", plant = "ideal", runs = "5"] = process.argv.slice(2);
const RUNS = Number(runs);
const server = await serve({ log: false });
const browser = await launchChromium();
try {
  const page = await browser.newPage();
  // Any page of the server will do to import the module from; the bench page stops at once on
  // a build that does not exist.
  await page.goto(`${server.url}bench/index.html?pkg=pkg-none`);
  await page.evaluate(async ([pkg, controller, plant]) => {
    const core = await import(`../${pkg}/cdcr_wasm.js`);
    await core.default();
    window.core = core;
    // Warm-up runs: the engine's optimising compiler replaces its baseline code meanwhile.
    for (let i = 0; i < 2; i++) {
      const e = new core.JsExperiment(core.paperConfig("spiral", controller, plant, 0n));
      e.run();
      e.free();
    }
  }, [pkg, controller, plant]);
  const cdp = await page.context().newCDPSession(page);
  await cdp.send("Profiler.enable");
  await cdp.send("Profiler.setSamplingInterval", { interval: 50 });
  await cdp.send("Profiler.start");
  const ms = await page.evaluate(([controller, plant, runs]) => {
    const started = performance.now();
    for (let seed = 0; seed < runs; seed++) {
      const e = new window.core.JsExperiment(window.core.paperConfig("spiral", controller, plant, BigInt(seed)));
      e.run();
      e.free();
    }
    return performance.now() - started;
  }, [controller, plant, RUNS]);
  const { profile } = await cdp.send("Profiler.stop");
  const self = new Map();
  let total = 0;
  for (const node of profile.nodes) {
    const name = node.callFrame.functionName || "(anonymous)";
    self.set(name, (self.get(name) ?? 0) + node.hitCount);
    total += node.hitCount;
  }
  console.log(`${controller} (${plant}), ${RUNS} spiral runs in ${ms.toFixed(1)} ms under the profiler, ${total} samples, ${pkg}`);
  for (const [name, hits] of [...self].sort((a, b) => b[1] - a[1]).slice(0, 20)) {
    const shown = name.replace(/^_ZN/, "").replace(/::h[0-9a-f]{16}$/, "");
    console.log(`${(100 * hits / total).toFixed(1).padStart(5)} %  ${shown}`);
  }
} finally {
  await browser.close();
  await server.close();
}
