// The weight of the teaching page (issue 15, "a light page"): a cold load, in a fresh browser
// context, transfers at most 600 KB (response headers and bodies as they come over the network,
// the worker's requests included), loads nothing from node_modules/, gets the wasm's body once
// (the worker's request for it is a 304 answered from the cache), and a second load sends no
// bodies at all. Run with `node --test web/tests/` as scripts/test-web.sh does (needs web/pkg/
// and web/dist/, which scripts/wasm-bundle.sh builds).
import { test } from "node:test";
import assert from "node:assert/strict";
import { pageSetUp } from "./setup.mjs";

const BUDGET_BYTES = 600_000;

const env = pageSetUp();

// Loads the page in `page` until its readiness mark; resolves to the bytes transferred and what
// the server answered meanwhile.
async function load(page, go = () => page.goto(env.server.url)) {
  const sizes = [];
  const urls = [];
  const onFinished = (request) => {
    urls.push(request.url());
    sizes.push(request.sizes().then((s) => s.responseHeadersSize + s.responseBodySize));
  };
  page.on("requestfinished", onFinished);
  const first = env.server.requests.length;
  await go();
  await page.waitForFunction(() => Number.isFinite(window.cdcr?.readyAt) && !document.getElementById("run").disabled, null, { timeout: 60_000 });
  await page.waitForTimeout(300); // the last requestfinished events
  page.off("requestfinished", onFinished);
  return { bytes: (await Promise.all(sizes)).reduce((a, b) => a + b, 0), urls, answered: env.server.requests.slice(first) };
}

test("a cold load transfers at most 600 KB and the wasm once", async () => {
  const context = await env.browser.newContext();
  const page = await context.newPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  const { bytes, urls, answered } = await load(page);
  const table = answered.map((r) => `${r.method} ${r.path} ${r.status} ${r.encoding ?? "identity"} ${r.bytes}`).join("\n");
  assert.ok(bytes <= BUDGET_BYTES, `${bytes} bytes transferred, over ${BUDGET_BYTES}:\n${table}`);
  assert.deepEqual(urls.filter((u) => u.includes("/node_modules/")), []);
  const wasm = answered.filter((r) => r.path.split("?")[0].endsWith(".wasm"));
  assert.equal(wasm.filter((r) => r.status === 200).length, 1, `the wasm's body is sent once:\n${table}`);
  assert.ok(wasm.every((r) => r.status === 200 || r.status === 304), table);
  // Every script, stylesheet and the wasm came compressed (Chromium accepts brotli).
  const plain = answered.filter((r) => r.status === 200 && r.method === "GET" && /\.(js|css|wasm)$/.test(r.path) && !r.encoding);
  assert.deepEqual(plain, []);
  assert.deepEqual(errors, []);
  await context.close();
});

test("a second load sends no bodies: every file is revalidated with a 304", async () => {
  const context = await env.browser.newContext();
  const page = await context.newPage();
  await load(page);
  const { answered } = await load(page, () => page.reload());
  const bodies = answered.filter((r) => r.method === "GET" && r.status === 200);
  assert.deepEqual(bodies, [], "nothing changed between the loads");
  assert.ok(answered.some((r) => r.status === 304));
  await context.close();
});
