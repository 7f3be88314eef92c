// The page tests' set-up, shared by page.test.mjs, lesson.test.mjs, pool.test.mjs,
// recorded.test.mjs and weight.test.mjs: a static server for web/ (serve.mjs) and Debian's
// Chromium (chromium.mjs), started before a file's tests and closed after them; a page opened
// in a fresh browser context, its console errors collected, once it is ready; and the native
// cdcr to compare the page with. (rig.test.mjs starts its bridges with bridge.mjs.)
import { before, after } from "node:test";
import { execFileSync } from "node:child_process";
import { existsSync } from "node:fs";
import { launchChromium } from "./chromium.mjs";
import { serve } from "./serve.mjs";
import { repo } from "./bridge.mjs";

// Registers the file's before and after hooks: the static server and the browser. Returns
// {server, browser}, filled in once the before hook has run.
export function pageSetUp() {
  const env = { server: null, browser: null };
  before(async () => {
    env.server = await serve();
    env.browser = await launchChromium();
  });
  after(async () => {
    await env.browser?.close();
    await env.server?.close();
  });
  return env;
}

// A fresh page at `url` in a context of its own (`context`: its options; `init`: [script, arg]
// for addInitScript, run before the page's own), with its console errors and uncaught errors
// collected, once body[data-state] is one of `ready`; `unfold` then opens the advanced
// parameters' groups (folded by default) so that a test can fill them. Resolves to
// {page, errors, close}.
export async function openPage(browser, url, { context: options = {}, init = null, ready, unfold = false, timeout = 30_000 }) {
  const context = await browser.newContext(options);
  if (init) await context.addInitScript(...init);
  const page = await context.newPage();
  const errors = [];
  page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(url);
  await page.waitForFunction((states) => states.includes(document.body.dataset.state), ready, { timeout });
  if (unfold) await page.evaluate(() => { for (const d of document.querySelectorAll("details.group")) d.open = true; });
  return { page, errors, close: () => context.close() };
}

// Until the page's run is done (or failed).
export const waitDone = (page, timeout = 120_000) =>
  page.waitForFunction(() => ["done", "error"].includes(document.body.dataset.state), null, { timeout });

// What the native `cdcr run ARGS…` prints, parsed: $CDCR_BIN, else a built cdcr under
// target*/release, else `cargo run --release`.
export function nativeRun(args) {
  const bin = [process.env.CDCR_BIN, `${repo}target/release/cdcr`, "/work/target-web/release/cdcr"].find((p) => p && existsSync(p));
  const out = bin
    ? execFileSync(bin, ["run", ...args], { encoding: "utf8" })
    : execFileSync("cargo", ["run", "--quiet", "--release", "--bin", "cdcr", "--", "run", ...args], { cwd: repo, encoding: "utf8" });
  return JSON.parse(out);
}
