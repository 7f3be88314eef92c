// A cdcr-bridge for the page tests: started from $CDCR_BRIDGE_BIN (default
// target/release/cdcr-bridge), serving web/ on a free loopback port with a test token. Builds
// nothing (scripts/test-web.sh builds it); `skip` says why the bridge tests cannot run.
import { spawn } from "node:child_process";
import { existsSync } from "node:fs";
import { join } from "node:path";
import { fileURLToPath } from "node:url";

export const repo = fileURLToPath(new URL("../..", import.meta.url));
export const bridgeBin = process.env.CDCR_BRIDGE_BIN ?? join(repo, "target/release/cdcr-bridge");
export const skip = !process.env.CDCR_BRIDGE_BIN && !existsSync(bridgeBin)
  ? `no bridge at ${bridgeBin} (build it, or set CDCR_BRIDGE_BIN)` : false;
export const TOKEN = `page-test-${process.pid}-${Date.now()}`;

// Starts the bridge on `bind` (on `rig`, with the run log `db`); resolves to {child, url} once
// it prints its address.
export function startBridge(bind, rig, db) {
  const child = spawn(bridgeBin, [...rig, "--bind", bind, "--db", db, "--web-dir", join(repo, "web")], {
    env: { ...process.env, CDCR_BRIDGE_TOKEN: TOKEN, RUST_LOG: "warn" },
    stdio: ["ignore", "pipe", "pipe"],
  });
  let stderr = "";
  child.stderr.on("data", (d) => { stderr += d; });
  return new Promise((resolve, reject) => {
    let out = "";
    const timer = setTimeout(() => reject(new Error(`the bridge did not start in 15 s: ${stderr}`)), 15_000);
    child.stdout.on("data", (d) => {
      out += d;
      const m = out.match(/on (http:\/\/[0-9.:]+\/)/);
      if (m) { clearTimeout(timer); resolve({ child, url: m[1] }); }
    });
    child.on("exit", (code) => { clearTimeout(timer); reject(new Error(`the bridge exited (${code}): ${stderr}`)); });
  });
}

// Kills a bridge that startBridge started, and waits for it to exit.
export async function killBridge({ child }) {
  if (child.exitCode !== null || child.signalCode !== null) return;
  const exited = new Promise((resolve) => child.once("exit", resolve));
  child.kill("SIGKILL");
  await exited;
}
