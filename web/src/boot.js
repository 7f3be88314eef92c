// What index.html's first script started, for the page's modules: the WebAssembly core's
// compilation (`wasmModule`, a promise of the WebAssembly.Module, for
// `init({ module_or_path })`), `experimentWorker()` (a new experiment worker, dist/worker.js,
// given the compiled core as soon as it is ready), the page's own worker and `workerReady`
// (its "ready" message). They start there, as the HTML is read, not once the modules have
// arrived; see index.html.
const boot = globalThis.cdcrBoot;
if (!boot) throw new Error("cdcr: index.html's start-up script has not run");

export const { wasmModule, experimentWorker, worker, workerReady } = boot;
