// A static server for web/ on 127.0.0.1 (an ephemeral port), cross-origin isolated so that
// performance.now() has 5 µs resolution. Used by the tests and the benchmark.
//
// It serves as the bridge does: brotli or gzip to a browser that accepts them (the copy that
// web/build.mjs wrote beside the file, or, where that is missing or older than the file, one
// compressed here and kept in memory), `Cache-Control: no-cache` with an ETag and
// Last-Modified, so that a second request for a file (the worker's for the wasm) is answered
// from the browser's cache after a 304; and nothing under node_modules/, which the page does
// not load. `serve({ plain: true })` serves as this server did before (every file as it is, no
// compression, no cache headers): measure.mjs's "before".
import { createServer } from "node:http";
import { readFile, stat } from "node:fs/promises";
import { extname, join, normalize } from "node:path";
import { fileURLToPath } from "node:url";
import { promisify } from "node:util";
import { brotliCompress, constants, gzip } from "node:zlib";

const root = fileURLToPath(new URL("..", import.meta.url));
const types = { ".html": "text/html", ".js": "text/javascript", ".mjs": "text/javascript", ".wasm": "application/wasm", ".json": "application/json", ".css": "text/css", ".png": "image/png", ".svg": "image/svg+xml" };
// What is worth compressing (a PNG is compressed already).
const compressible = new Set([".html", ".js", ".mjs", ".wasm", ".json", ".css", ".svg"]);
const encoders = {
  br: promisify(brotliCompress),
  gzip: promisify(gzip),
};
const options = {
  br: (size) => ({ params: { [constants.BROTLI_PARAM_QUALITY]: 5, [constants.BROTLI_PARAM_SIZE_HINT]: size } }),
  gzip: () => ({ level: 6 }),
};
const siblings = { br: "br", gzip: "gz" };

// The encoding to send for `accept` (an Accept-Encoding header): br, then gzip, else null.
export function negotiate(accept = "") {
  const q = {};
  for (const part of accept.split(",")) {
    const [name, ...params] = part.trim().toLowerCase().split(";");
    const weight = params.map((p) => p.trim()).find((p) => p.startsWith("q="));
    q[name] = weight ? Number(weight.slice(2)) : 1;
  }
  const of = (name) => q[name] ?? q["*"] ?? 0;
  return ["br", "gzip"].find((e) => of(e) > 0) ?? null;
}

// Starts the server; resolves to {url, close, requests}: `requests` lists what it answered,
// {path, method, status, encoding, bytes} (the body's bytes as sent), for measure.mjs and the
// tests (empty with `log: false`).
export async function serve({ plain = false, log = true } = {}) {
  const memory = new Map(); // `${file} ${encoding}` → {mtimeMs, size, body}
  const requests = [];

  // The body of `file` (whose stat is `info`) in `encoding`.
  async function encoded(file, info, encoding) {
    const copy = `${file}.${siblings[encoding]}`;
    const copyInfo = await stat(copy).catch(() => null);
    if (copyInfo?.isFile() && copyInfo.mtimeMs >= info.mtimeMs) return readFile(copy);
    const key = `${file} ${encoding}`;
    const kept = memory.get(key);
    if (kept && kept.mtimeMs === info.mtimeMs && kept.size === info.size) return kept.body;
    const body = await encoders[encoding](await readFile(file), options[encoding](info.size));
    memory.set(key, { mtimeMs: info.mtimeMs, size: info.size, body });
    return body;
  }

  const server = createServer(async (req, res) => {
    const answer = (status, headers, body, encoding = null) => {
      if (log) requests.push({ path: req.url, method: req.method, status, encoding, bytes: req.method === "HEAD" ? 0 : body?.length ?? 0 });
      res.writeHead(status, headers);
      res.end(req.method === "HEAD" ? undefined : body);
    };
    const isolation = { "cross-origin-opener-policy": "same-origin", "cross-origin-embedder-policy": "require-corp" };
    try {
      const path = normalize(decodeURIComponent(new URL(req.url, "http://localhost").pathname));
      if (path.includes("..")) throw new Error("outside the root");
      if (!plain && path.split("/").includes("node_modules")) throw new Error("not a file of the page");
      const file = join(root, path.endsWith("/") ? join(path, "index.html") : path);
      const type = types[extname(file)] ?? "application/octet-stream";
      if (plain) {
        answer(200, { "content-type": type, ...isolation }, await readFile(file));
        return;
      }
      const info = await stat(file);
      if (!info.isFile()) throw new Error("not a file");
      const encoding = compressible.has(extname(file)) ? negotiate(req.headers["accept-encoding"]) : null;
      const etag = `W/"${info.size.toString(36)}-${Math.round(info.mtimeMs * 1000).toString(36)}-${encoding ?? "identity"}"`;
      const caching = { "cache-control": "no-cache", etag, "last-modified": info.mtime.toUTCString(), vary: "accept-encoding" };
      const known = req.headers["if-none-match"];
      if (known && known.split(",").some((t) => t.trim() === etag)) {
        answer(304, { ...caching, ...isolation });
        return;
      }
      const body = encoding ? await encoded(file, info, encoding) : await readFile(file);
      answer(200, {
        "content-type": type,
        "content-length": body.length,
        ...(encoding ? { "content-encoding": encoding } : {}),
        ...caching,
        ...isolation,
      }, body, encoding);
    } catch {
      answer(404, {}, "not found");
    }
  });
  await new Promise((resolve) => server.listen(0, "127.0.0.1", resolve));
  const { port } = server.address();
  return { url: `http://127.0.0.1:${port}/`, requests, close: () => new Promise((resolve) => server.close(resolve)) };
}

// `node tests/serve.mjs` serves web/ until interrupted.
if (process.argv[1] === fileURLToPath(import.meta.url)) {
  const { url } = await serve({ log: false });
  console.log(`serving web/ at ${url}`);
}
