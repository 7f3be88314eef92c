// Writes web/manifest.json: every file the teaching page loads, found by following what it
// loads from web/index.html (stylesheets, scripts, the import map, ES module imports static
// and dynamic, `new URL("…", import.meta.url)` for workers and the wasm binary, and
// `new URL("…", document.baseURI)` in the page's inline scripts, CSS `url()`),
// so that the bridge serves exactly those and nothing else under web/ (no package.json, no
// node_modules — the import map points at web/dist/ — no READMEs). Run by web/build.mjs (from
// scripts/wasm-bundle.sh) once the bundle and dist/ are built; the page's own changes keep the
// list right by themselves.
//
//   node scripts/web-manifest.mjs [WEB_DIR]      # default: web
import { readFileSync, writeFileSync, existsSync, statSync } from "node:fs";
import { dirname, join, normalize, relative, resolve, sep } from "node:path";

const web = resolve(process.argv[2] ?? "web");
const found = new Set();
const problems = [];

const html = readFileSync(join(web, "index.html"), "utf8");
found.add("index.html");

// The import map: bare specifiers and prefixes → paths.
const imports = {};
const map = html.match(/<script type="importmap">([\s\S]*?)<\/script>/);
if (map) Object.assign(imports, JSON.parse(map[1]).imports ?? {});

function mapped(specifier) {
  if (imports[specifier]) return imports[specifier];
  const prefix = Object.keys(imports)
    .filter((k) => k.endsWith("/") && specifier.startsWith(k))
    .sort((a, b) => b.length - a.length)[0];
  return prefix ? imports[prefix] + specifier.slice(prefix.length) : null;
}

// Resolves `specifier` as loaded from the file `from` (a path relative to web/), or null for
// what is not a file of the page (data: and absolute URLs).
function resolveFrom(from, specifier) {
  if (/^(data:|blob:|https?:|\/\/|#)/.test(specifier)) return null;
  let target = specifier;
  if (!target.startsWith(".") && !target.startsWith("/")) {
    target = mapped(specifier);
    if (target === null) {
      problems.push(`${from}: "${specifier}" is not in the import map`);
      return null;
    }
    from = "index.html"; // import-map targets are relative to the page
  }
  const base = target.startsWith("/") ? web : dirname(join(web, from));
  const path = normalize(join(base, target.split(/[?#]/)[0]));
  const rel = relative(web, path);
  if (rel.startsWith("..") || rel.includes(`..${sep}`)) {
    problems.push(`${from}: "${specifier}" is outside ${web}`);
    return null;
  }
  return rel.split(sep).join("/");
}

const queue = [];
function add(from, specifier) {
  const rel = resolveFrom(from, specifier);
  if (rel === null || found.has(rel)) return;
  if (!existsSync(join(web, rel)) || !statSync(join(web, rel)).isFile()) {
    problems.push(`${from}: "${specifier}" → ${rel} does not exist (is the bundle built?)`);
    return;
  }
  found.add(rel);
  if (/\.(m?js|css)$/.test(rel)) queue.push(rel);
}

for (const m of html.matchAll(/<(?:script|link|img)\b[^>]*?\b(?:src|href)="([^"]+)"/g)) add("index.html", m[1]);
// The page's inline scripts: URLs relative to the page (`new URL("…", document.baseURI)`: the
// wasm binary and the experiment worker that the first script starts).
for (const [, script] of html.matchAll(/<script>([\s\S]*?)<\/script>/g)) {
  for (const m of script.matchAll(/new URL\(\s*["']([^"']+)["']\s*,\s*document\.baseURI\s*\)/g)) add("index.html", m[1]);
}

while (queue.length) {
  const file = queue.shift();
  const text = readFileSync(join(web, file), "utf8");
  if (file.endsWith(".css")) {
    for (const m of text.matchAll(/url\(\s*["']?([^"')]+)["']?\s*\)/g)) add(file, m[1]);
    continue;
  }
  const patterns = [
    /\bimport\s[^'"]*?\bfrom\s*["']([^"']+)["']/g, // import x from "…", import { … } from "…"
    /\bexport\s[^'"]*?\bfrom\s*["']([^"']+)["']/g, // export … from "…"
    /\bimport\s*["']([^"']+)["']/g, // import "…"
    /\bimport\(\s*["']([^"']+)["']\s*\)/g, // import("…")
  ];
  for (const pattern of patterns) for (const m of text.matchAll(pattern)) add(file, m[1]);
  // Workers and the wasm binary: a URL relative to the module, "./" or not.
  for (const m of text.matchAll(/new URL\(\s*["']([^"']+)["']\s*,\s*import\.meta\.url\s*\)/g)) {
    const url = m[1];
    add(file, /^(\.|\/|[a-z]+:)/.test(url) ? url : `./${url}`);
  }
}

if (problems.length) {
  console.error(`web-manifest: ${problems.join("\n  ")}`);
  process.exit(1);
}
const files = [...found].sort();
writeFileSync(join(web, "manifest.json"), `${JSON.stringify({ files }, null, 1)}\n`);
let bytes = 0;
for (const f of files) bytes += statSync(join(web, f)).size;
console.log(`manifest: web/manifest.json lists ${files.length} files, ${bytes} bytes`);
