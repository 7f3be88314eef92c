// `node web/tests/screenshots.mjs`: the page's first screen at 1440×900 and 390×844 (headless
// Chromium, before a run), written to docs/screenshots/ for the README. Needs web/pkg/ and
// web/node_modules/ (scripts/serve-web.sh or scripts/test-web.sh builds them).
import { mkdirSync } from "node:fs";
import { fileURLToPath } from "node:url";
import { launchChromium } from "./chromium.mjs";
import { serve } from "./serve.mjs";

const out = fileURLToPath(new URL("../../docs/screenshots/", import.meta.url));
mkdirSync(out, { recursive: true });
const server = await serve();
const browser = await launchChromium();
try {
  for (const [width, height] of [[1440, 900], [390, 844]]) {
    const phone = width < 500;
    const context = await browser.newContext({ viewport: { width, height }, isMobile: phone, hasTouch: phone, deviceScaleFactor: 1 });
    const page = await context.newPage();
    await page.goto(server.url);
    await page.waitForFunction(() => document.body.dataset.state === "idle", null, { timeout: 30_000 });
    await page.waitForTimeout(500);
    const run = await page.locator("#run").boundingBox();
    const file = `${out}first-screen-${width}x${height}.png`;
    await page.screenshot({ path: file });
    console.log(`${file}: Run at y = ${Math.round(run.y)} px`);
    await context.close();
  }
} finally {
  await browser.close();
  await server.close();
}
