// Measures the teaching page on localhost (not a test): time to interactive, from navigation
// start until the wasm is initialised, the worker is ready and Run is enabled; and the frame
// rate of the 3D replay of a circle run with qpso-mpc, pso-mpc and mpc (requestAnimationFrame
// callbacks over ~3 s of replay at 0.25× so it does not end first). Prints JSON.
// `node web/tests/measure.mjs [screenshot.png]`
import { chromium } from "playwright-core";
import { serve } from "./serve.mjs";

const server = await serve();
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
  args: ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"],
});
try {
  const context = await browser.newContext({ viewport: { width: 1400, height: 1300 } });
  const page = await context.newPage();
  await page.goto(server.url);
  await page.waitForFunction(() => window.cdcr?.readyAt !== undefined && !document.getElementById("run").disabled, null, { timeout: 60_000 });
  const tti = await page.evaluate(() => ({
    tti_ms: window.cdcr.readyAt,
    dom_content_loaded_ms: performance.getEntriesByType("navigation")[0].domContentLoadedEventEnd,
  }));

  await page.selectOption("#task", "circle");
  for (const c of ["pso-mpc", "mpc"]) await page.check(`input[name=controller][value="${c}"]`);
  const runStart = Date.now();
  await page.click("#run");
  await page.waitForFunction(() => ["done", "error"].includes(document.body.dataset.state), null, { timeout: 120_000 });
  const runMs = Date.now() - runStart;
  // Stop the automatic replay, then replay slowly and count frames.
  if ((await page.textContent("#replay")) === "Stop") await page.click("#replay");
  await page.selectOption("#replay-speed", "0.25");
  await page.click("#replay");
  const replay = await page.evaluate(() => new Promise((resolve) => {
    let frames = 0;
    const start = performance.now();
    const longest = { gap: 0, last: start };
    const tick = (now) => {
      frames++;
      longest.gap = Math.max(longest.gap, now - longest.last);
      longest.last = now;
      if (now - start < 3000) requestAnimationFrame(tick);
      else resolve({ frames, seconds: (now - start) / 1000, longest_frame_ms: longest.gap, still_replaying: document.getElementById("replay").textContent === "Stop" });
    };
    requestAnimationFrame(tick);
  }));
  if (process.argv[2]) await page.screenshot({ path: process.argv[2], fullPage: true });
  console.log(JSON.stringify({
    ...tti,
    run_ms: runMs,
    controllers: await page.evaluate(() => window.cdcr.runs.map((r) => r.controller)),
    replay_fps: replay.frames / replay.seconds,
    ...replay,
  }));
} finally {
  await browser.close();
  await server.close();
}
