// Runs web/bench/index.html in headless Chromium (Debian's, through playwright-core) against a
// static server on localhost (tests/serve.mjs), and prints the page's benchmark result as JSON.
import { chromium } from "playwright-core";
import { serve } from "../tests/serve.mjs";

// The same static server as the page tests: cross-origin isolated, so performance.now() has
// 5 µs resolution instead of 100 µs.
const server = await serve();

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
  args: ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"],
});
try {
  const page = await browser.newPage();
  const repeat = process.argv[2] ?? "3";
  const pkg = process.argv[3] ?? "pkg"; // web/pkg, or e.g. pkg-nosimd
  await page.goto(`${server.url}bench/index.html?repeat=${repeat}&pkg=${pkg}`);
  await page.waitForFunction(() => window.benchResult !== undefined, null, { timeout: 300_000 });
  const result = await page.evaluate(() => window.benchResult);
  console.log(JSON.stringify({ browser: browser.version(), pkg, ...result }, null, 2));
} finally {
  await browser.close();
  await server.close();
}
