// What index.html's first script started, for the page's modules: the WebAssembly core's
// compilation (`wasmModule`, a promise of the WebAssembly.Module, for
// `init({ module_or_path })`), `experimentWorker()` (a new experiment worker, dist/worker.js,
// given the compiled core as soon as it is ready), the page's own worker and `workerReady`
// (its "ready" message). They start there, as the HTML is read, not once the modules have
// arrived; see index.html. `worker` is a pool of such workers behind one worker's interface.
import { experimentPool } from "./pool.js";

const boot = globalThis.cdcrBoot;
if (!boot) throw new Error("cdcr: index.html's start-up script has not run");

export const { wasmModule, experimentWorker, workerReady } = boot;

// The page's experiments run on as many workers as the machine has cores (four at most: the
// page compares up to four controllers), the first of them index.html's; src/pool.js.
export const WORKERS = Math.max(1, Math.min(4, navigator.hardwareConcurrency || 1));
export const worker = experimentPool(boot.worker, experimentWorker, WORKERS);
boot.pool = worker; // window.cdcrBoot.pool: for the tests and the console
