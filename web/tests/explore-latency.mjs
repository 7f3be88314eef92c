// Explore mode's latency (issue 15), for measure.mjs: from an edit of a field to the redrawn
// plots and table, on a page with explore mode on. Each edit changes the increment weight C and
// waits for its redraw before the next (page.explored records both times, performance.now()).
// Returns the latencies, ms, per experiment: a 628-step QPSO-MPC spiral (the case) and
// the circle with three controllers side by side; the spiral with the three linear controllers
// and with all four (issue 18's budget: ≤ 150 ms and ≤ 500 ms). `cores` (optional) is what the
// page's navigator says, so the experiment pool (src/pool.js) has that many workers.
export const EXPLORE_CASES = [
  { name: "qpso-mpc spiral (628 steps)", query: "?v=3&task=spiral&controller=qpso-mpc&plant=ideal&seed=0" },
  { name: "3 controllers, circle (125 steps each)", query: "?v=3&task=circle&controller=qpso-mpc&plant=ideal&seed=0&compare=pso-mpc,mpc" },
  { name: "3 linear controllers, spiral", query: "?v=3&task=spiral&controller=qpso-mpc&plant=ideal&seed=0&compare=pso-mpc,mpc" },
  { name: "4 controllers, spiral", query: "?v=3&task=spiral&controller=qpso-mpc&plant=ideal&seed=0&compare=pso-mpc,mpc,qpso-nmpc" },
];

export async function exploreLatencies(browser, base, { edits = 15, cases = EXPLORE_CASES, cores = null } = {}) {
  const out = [];
  for (const c of cases) {
    const context = await browser.newContext({ viewport: { width: 1440, height: 900 } });
    if (cores) await context.addInitScript((n) => Object.defineProperty(navigator, "hardwareConcurrency", { get: () => n }), cores);
    const page = await context.newPage();
    await page.goto(base + c.query);
    await page.waitForFunction(() => document.body.dataset.state === "done", null, { timeout: 120_000 });
    await page.check("#explore");
    await page.waitForFunction(() => document.body.dataset.state === "done" && window.cdcr.explored.length === 1, null, { timeout: 120_000 });
    await page.evaluate(() => { document.getElementById("group-weights").open = true; });
    const start = Number(await page.inputValue("#w_increment"));
    for (let i = 1; i <= edits; i++) {
      const seen = await page.evaluate(() => window.cdcr.explored.length);
      await page.fill("#w_increment", String(start * (1 + 0.1 * i)));
      await page.waitForFunction((n) => window.cdcr.explored.length > n && document.body.dataset.state === "done", seen, { timeout: 120_000 });
    }
    const latencies = await page.evaluate(() => window.cdcr.explored.slice(1).map((e) => e.drawn - e.edit));
    out.push({ name: c.name, latencies, workers: await page.evaluate(() => window.cdcrBoot.pool.size) });
    await context.close();
  }
  return out;
}
