// Builds what the teaching page loads besides its own sources and web/pkg/, and what serves it
// light. Run by scripts/wasm-bundle.sh once web/pkg/ is built:
//   1. web/dist/ (git-ignored): three (build/three.module.js with three.core.js), each three
//      addon that web/src/ imports (`three/addons/…`, "three" left to the import map) and uPlot,
//      as minified ES modules (esbuild), and uPlot's stylesheet. index.html's import map points
//      at them, so nothing under node_modules/ is loaded. A file is rewritten only when its
//      content changes, so that browsers revalidate it with a 304.
//   2. web/manifest.json: scripts/web-manifest.mjs, the files the page loads.
//   3. a brotli (`.br`, quality 11) and a gzip (`.gz`, level 9) copy beside each file of the
//      manifest (git-ignored), which tests/serve.mjs and cdcr-bridge send to browsers that
//      accept them as long as the copy is not older than the file (each copy is dated with its
//      file, so an edited source goes out as it is until the next build). A copy that is not
//      smaller than the file is not written.
//
//   node web/build.mjs
import { execFileSync } from "node:child_process";
import { existsSync, mkdirSync, readFileSync, readdirSync, rmSync, statSync, utimesSync, writeFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";
import { promisify } from "node:util";
import { brotliCompress, brotliDecompressSync, constants, gunzipSync, gzip } from "node:zlib";
import * as esbuild from "esbuild";

const web = fileURLToPath(new URL(".", import.meta.url));
const dist = join(web, "dist");
const modules = join(web, "node_modules");

// `path` under web/ with `bytes`, written only if it differs from what is there.
function put(path, bytes) {
  if (existsSync(path) && readFileSync(path).equals(bytes)) return false;
  mkdirSync(dirname(path), { recursive: true });
  writeFileSync(path, bytes);
  return true;
}

// The JavaScript files under `dir`, recursively.
const sources = (dir) => readdirSync(dir, { withFileTypes: true }).flatMap((e) =>
  e.isDirectory() ? sources(join(dir, e.name)) : /\.m?js$/.test(e.name) ? [join(dir, e.name)] : []);

// 1. The libraries, minified: [source under node_modules/, output under dist/].
const addons = new Set();
for (const file of sources(join(web, "src"))) {
  for (const m of readFileSync(file, "utf8").matchAll(/["']three\/addons\/([^"']+)["']/g)) addons.add(m[1]);
}
const builds = [
  ["three/build/three.module.js", "three.module.min.js"],
  ["uplot/dist/uPlot.esm.js", "uPlot.esm.min.js"],
  ...[...addons].sort().map((a) => [`three/examples/jsm/${a}`, `three/addons/${a}`]),
];
const wanted = new Set(["uPlot.min.css"]);
let changed = 0;
for (const [from, to] of builds) {
  const result = await esbuild.build({
    entryPoints: [join(modules, from)],
    bundle: true,
    format: "esm",
    minify: true,
    target: "es2022",
    external: ["three", "three/*"],
    legalComments: "eof", // three's and uPlot's MIT notices stay in the files
    write: false,
    logLevel: "warning",
  });
  changed += put(join(dist, to), Buffer.from(result.outputFiles[0].contents));
  wanted.add(to);
}
changed += put(join(dist, "uPlot.min.css"), readFileSync(join(modules, "uplot/dist/uPlot.min.css")));

// 1b. The page's own modules as one (dist/page.js, what index.html loads): src/main.js with
// everything it imports (three, its addons and uPlot included), so the browser gets the module
// graph in one request instead of three rounds of them (the wasm's compilation and the
// experiment worker start before it, in index.html's first script). The workers are bundles of
// their own: the experiment worker (dist/worker.js: src/worker.js with the wasm's glue), which
// index.html starts, and the rig's link (dist/rig-link.js, from src/rig/rig-link.js), which
// src/rig/index.js starts with `new URL("./rig-link.js", import.meta.url)`, so from dist/.
// The import map's names (index.html), onto the libraries' sources under node_modules/.
const importMap = {
  name: "import-map",
  setup(build) {
    build.onResolve({ filter: /^(three|uplot)(\/|$)/ }, ({ path }) => {
      if (path === "three") return { path: join(modules, "three/build/three.module.js") };
      if (path.startsWith("three/addons/")) return { path: join(modules, "three/examples/jsm", path.slice("three/addons/".length)) };
      if (path === "uplot") return { path: join(modules, "uplot/dist/uPlot.esm.js") };
      return undefined;
    });
  },
};
// wasm-bindgen's glue finds the wasm beside itself (web/pkg/); from dist/ that is ../pkg/. (The
// page always hands it the compiled module, so this is the glue's fallback only.)
const wasmBeside = {
  name: "wasm-beside-the-glue",
  setup(build) {
    build.onLoad({ filter: /pkg[\\/]cdcr_wasm\.js$/ }, ({ path }) => ({
      contents: readFileSync(path, "utf8").replaceAll("new URL('cdcr_wasm_bg.wasm', import.meta.url)", "new URL('../pkg/cdcr_wasm_bg.wasm', import.meta.url)"),
      loader: "js",
    }));
  },
};
const pageBuilds = [
  ["src/main.js", "page.js", [wasmBeside]],
  ["src/worker.js", "worker.js", [wasmBeside]],
  ["src/rig/rig-link.js", "rig-link.js", []],
];
for (const [from, to, plugins] of pageBuilds) {
  const result = await esbuild.build({
    entryPoints: [join(web, from)],
    bundle: true,
    format: "esm",
    minify: !process.env.PROFILE_NAMES,
    target: "es2022",
    plugins: [...plugins, importMap],
    legalComments: "eof",
    write: false,
    logLevel: "warning",
  });
  changed += put(join(dist, to), Buffer.from(result.outputFiles[0].contents));
  wanted.add(to);
}
// What an earlier build left that this one did not make (an addon no longer imported).
for (const file of readdirSync(dist, { recursive: true })) {
  const rel = String(file).split("\\").join("/");
  const base = rel.replace(/\.(br|gz)$/, "");
  if (statSync(join(dist, rel)).isFile() && !wanted.has(base)) rmSync(join(dist, rel));
}
console.log(`dist: ${wanted.size} files in web/dist/ (${changed} rewritten)`);

// 2. The manifest.
execFileSync(process.execPath, [join(web, "../scripts/web-manifest.mjs"), web], { stdio: "inherit" });

// 3. The compressed copies, on zlib's threads (brotli at quality 11 takes seconds for the wasm).
const brotli = promisify(brotliCompress);
const gzipped = promisify(gzip);
const packers = {
  br: (b) => brotli(b, { params: { [constants.BROTLI_PARAM_QUALITY]: 11, [constants.BROTLI_PARAM_SIZE_HINT]: b.length } }),
  gz: (b) => gzipped(b, { level: 9 }),
};
const unpackers = { br: brotliDecompressSync, gz: gunzipSync };
const { files } = JSON.parse(readFileSync(join(web, "manifest.json"), "utf8"));
const total = { raw: 0, br: 0, gz: 0 };
let written = 0;
let dated = 0;
await Promise.all(files.flatMap((file) => {
  const path = join(web, file);
  const mtime = statSync(path).mtimeMs; // before the read: a copy is never newer than its source
  const body = readFileSync(path);
  total.raw += body.length;
  return Object.entries(packers).map(async ([ext, pack]) => {
    const copy = `${path}.${ext}`;
    // Dated with the file it was made from (to the next millisecond but one: Date's resolution
    // and the rounding of utimes), so that a source edited while it was being compressed is
    // newer than its copy.
    const date = () => utimesSync(copy, new Date(), new Date(Math.ceil(mtime) + 1));
    if (existsSync(copy)) {
      if (statSync(copy).mtimeMs >= mtime) {
        total[ext] += statSync(copy).size;
        return;
      }
      // A file rewritten with the same bytes (wasm-bindgen rewrites web/pkg/): its copy stands.
      let same = false;
      try {
        same = unpackers[ext](readFileSync(copy)).equals(body);
      } catch {} // not a valid copy: made again below
      if (same) {
        date();
        dated++;
        total[ext] += statSync(copy).size;
        return;
      }
    }
    const packed = await pack(body);
    if (packed.length < body.length) {
      writeFileSync(copy, packed);
      date();
      total[ext] += packed.length;
      written++;
    } else {
      rmSync(copy, { force: true });
      total[ext] += body.length;
    }
  });
}));
console.log(`compressed: the manifest's ${files.length} files, ${total.raw} bytes, are ${total.br} bytes as brotli, ${total.gz} as gzip (${written} copies written, ${dated} redated)`);
