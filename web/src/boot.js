// What the page needs longest, started before main.js's modules (three.js, uPlot) have loaded:
// the WebAssembly core's download and compilation, and the experiment worker. index.html loads
// this module first; main.js imports the same instance. The compiled module is shared: the page
// instantiates it, and every worker gets it in its first message ({type: "module"}), so the
// core is downloaded and compiled once, not once per worker.
const wasmUrl = new URL("../pkg/cdcr_wasm_bg.wasm", import.meta.url);
performance.mark("cdcr:boot");

async function compile() {
  try {
    return await WebAssembly.compileStreaming(fetch(wasmUrl));
  } catch {
    // A server that does not say application/wasm: compile from the bytes.
    const response = await fetch(wasmUrl);
    return WebAssembly.compile(await response.arrayBuffer());
  }
}

// The compiled core (a WebAssembly.Module), for `init({ module_or_path })`.
export const wasmModule = compile();
wasmModule.then(() => performance.mark("cdcr:wasm-compiled"), () => {});

// A new experiment worker (worker.js), given the compiled core as soon as it is ready; a
// failure to compile reaches the worker as `module: null`, and it then loads the core itself.
export function experimentWorker() {
  const worker = new Worker(new URL("../dist/worker.js", import.meta.url), { type: "module" });
  wasmModule.then(
    (module) => worker.postMessage({ type: "module", module }),
    () => worker.postMessage({ type: "module", module: null }),
  );
  return worker;
}

// The page's own worker, started now, and when it is ready (listened for here, before main.js
// runs: a message nobody listens for is lost), with its "ready" message.
export const worker = experimentWorker();
export const workerReady = new Promise((resolve) => {
  worker.addEventListener("message", ({ data }) => {
    if (data.type === "ready") { performance.mark("cdcr:worker-ready"); resolve(data); }
  });
});
