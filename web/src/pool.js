// Several experiment workers behind the interface of one (issue 18, explore mode's budget): the
// runs of a "start" are shared out among the workers (one controller each where there are as
// many workers as controllers), so that the page's re-run of four controllers costs about the
// slowest of them, not their sum, on a machine with the cores. What the page sees is one
// worker's messages (worker.js): one "progress" with the totals and every run's state in the
// order the page gave them, one "result" with every run once each worker has answered, "csv",
// "swarm" and "error" from whichever worker holds the controller. Each experiment is stepped by
// one worker exactly as a lone worker steps it, so the numbers are the same bit for bit.
//
// Runs are placed by what they last cost: each controller's median solver time per step, from
// its last result, the slowest first, each onto the worker with the least work so far (the
// longest-processing-time rule); a controller not yet measured counts as the slowest measured
// one, and before any result they are shared out in turn. With four controllers on two
// workers, QPSO-NMPC (ten times the others' step) then runs alone.
//
// `first` is the page's worker (started by index.html); `make()` makes another (given the
// compiled core, as boot.js does); `size` workers at most. The extra workers are made when the
// page is idle after the first is ready, or at the first start that needs them.

export function experimentPool(first, make, size) {
  const workers = [first];
  let onmessage = null;
  let run = 0; // the page's id of the current experiment
  let placed = []; // per run of the start, in the page's order: [worker index, index within it]
  let active = []; // the worker indices that hold runs of the current start
  let owner = new Map(); // controller → worker index
  const cost = new Map(); // controller → its last median solver time per step, µs
  const progress = new Map(); // worker index → its latest progress of the current run
  const results = new Map(); // worker index → its latest result of the current run
  // The merged results owed to the page, oldest first: each the set of workers whose result it
  // still waits for. A running start or a resume owes one (each worker answers when its runs
  // finish, or at a pause, which owes nothing of its own); a step owes one.
  let rounds = [];

  const emit = (data) => onmessage?.({ data });
  const newRound = () => ({ waiting: new Set(active), got: new Map() });

  function merged(of) {
    let done = 0, total = 0;
    for (const w of active) { done += of.get(w).done; total += of.get(w).total; }
    return { done, total };
  }

  function onProgress(w, data) {
    progress.set(w, data);
    if (!active.every((i) => progress.has(i))) return;
    const states = placed.map(([i, k]) => progress.get(i).states[k]);
    emit({ type: "progress", run, ...merged(progress), states });
  }

  // A worker's result belongs to the oldest round that waits for it; a round is answered with
  // its own results (a worker that had finished before it, and so did not answer, with its
  // last one), not with later ones that came in meanwhile.
  function onResult(w, data) {
    results.set(w, data);
    const round = rounds.find((r) => r.waiting.has(w));
    if (!round) return;
    round.waiting.delete(w);
    round.got.set(w, data);
    while (rounds.length > 0 && rounds[0].waiting.size === 0) {
      const { got } = rounds.shift();
      const of = new Map(active.map((i) => [i, got.get(i) ?? results.get(i)]));
      const runs = placed.map(([i, k]) => of.get(i).runs[k]);
      for (const r of runs) {
        const us = r?.metrics?.solver_time_median_us;
        if (Number.isFinite(us) && us > 0) cost.set(r.controller, us);
      }
      emit({ type: "result", run, ...merged(of), runs });
    }
  }

  function listen(w) {
    workers[w].addEventListener("message", ({ data }) => {
      switch (data.type) {
        case "ready": if (w === 0) emit(data); break;
        case "progress": if (data.run === run) onProgress(w, data); break;
        case "result": if (data.run === run) onResult(w, data); break;
        default: emit(data); // csv, swarm, error: answers to one request, or the run's end
      }
    });
  }
  listen(0);

  function grow(n) {
    while (workers.length < Math.min(n, size)) {
      workers.push(make());
      listen(workers.length - 1);
    }
  }
  // Made ahead, off the page's start, when the page is idle.
  first.addEventListener("message", ({ data }) => {
    if (data.type !== "ready" || size < 2) return;
    const later = globalThis.requestIdleCallback ?? ((f) => setTimeout(f, 500));
    later(() => grow(size), { timeout: 3000 });
  });

  const post = (w, data, transfer) => workers[w].postMessage(data, transfer);

  // The worker index of each run, in the page's order.
  function place(runs, n) {
    const known = runs.map((r) => cost.get(r.controller)).filter((c) => c !== undefined);
    if (known.length === 0) return runs.map((_, j) => j % n);
    const unknown = Math.max(...known);
    const order = runs.map((r, j) => [cost.get(r.controller) ?? unknown, j])
      .sort((a, b) => b[0] - a[0] || a[1] - b[1]);
    const load = new Array(n).fill(0);
    const at = new Array(runs.length);
    for (const [c, j] of order) {
      const w = load.indexOf(Math.min(...load));
      at[j] = w;
      load[w] += c;
    }
    return at;
  }

  function start(data) {
    grow(data.runs.length);
    const n = Math.max(1, Math.min(data.runs.length, workers.length));
    const shares = Array.from({ length: n }, () => []);
    const at = place(data.runs, n);
    placed = data.runs.map((r, j) => {
      const w = at[j];
      shares[w].push(r);
      return [w, shares[w].length - 1];
    });
    run = data.run ?? 0;
    // Either rule gives each of the first n workers a run; any other is reset.
    active = shares.map((_, w) => w);
    owner = new Map(data.runs.map((r, j) => [r.controller, placed[j][0]]));
    progress.clear();
    results.clear();
    rounds = data.paused ? [] : [newRound()];
    shares.forEach((runs, w) => post(w, { ...data, runs }));
    for (let w = n; w < workers.length; w++) post(w, { type: "reset" });
  }

  return {
    get onmessage() { return onmessage; },
    set onmessage(f) { onmessage = f; },
    // How many workers there are now, and which holds each run of the current start (tests).
    get size() { return workers.length; },
    get placement() { return placed.map(([w]) => w); },
    postMessage(data, transfer) {
      switch (data.type) {
        case "start": start(data); break;
        case "step": case "resume":
          rounds.push(newRound());
          for (const w of active) post(w, data);
          break;
        case "reset":
          active = []; placed = []; owner = new Map(); progress.clear(); results.clear(); rounds = [];
          for (let w = 0; w < workers.length; w++) post(w, data);
          break;
        case "csv": case "swarm": post(owner.get(data.controller) ?? 0, data, transfer); break;
        default: for (let w = 0; w < workers.length; w++) post(w, data, transfer);
      }
    },
    addEventListener(type, f) { first.addEventListener(type, f); },
  };
}
