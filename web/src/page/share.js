// Sharing by URL: Share writes the experiment as `?<configToQuery>&compare=…` into the address
// bar and the clipboard, and a page opened at such a link restores it.
import { configToQuery, queryToConfig } from "../../pkg/cdcr_wasm.js";
import { CONTROLLERS, checkWork } from "../config.js";
import { page, $, showAlert } from "./state.js";
import { describe, setForm } from "./form.js";
import { experimentConfigs } from "./experiment.js";

function shareQuery() {
  const query = configToQuery(JSON.stringify(page.configs[0]));
  const others = page.controllers.slice(1);
  return others.length ? `${query}&compare=${others.join(",")}` : query;
}

export async function share() {
  if (!page.configs.length && !experimentConfigs()) return;
  if (!page.configs.length) {
    const e = experimentConfigs();
    page.controllers = e.controllers;
    page.configs = e.configs;
  }
  const url = `${location.origin}${location.pathname}?${shareQuery()}`;
  history.replaceState(null, "", url);
  $("share-url").value = url;
  try {
    await navigator.clipboard.writeText(url);
    $("status").textContent = "link copied to the clipboard";
  } catch {
    $("status").textContent = "link in the box beside Share (the clipboard is not available)";
  }
}

// The controllers of a `compare=` list: each known to the core, each once (in order, without
// the shared link's own), so the list can never ask for more runs than there are controllers.
function compareList(text, first) {
  const names = text.split(",").filter(Boolean);
  const out = [];
  for (const c of names) {
    if (!CONTROLLERS.includes(c)) {
      const shown = c.length > 40 ? `${c.slice(0, 40)}…` : c;
      throw new Error(`unknown controller '${shown}' in compare (the controllers are ${CONTROLLERS.join(", ")})`);
    }
    if (c !== first && !out.includes(c)) out.push(c);
  }
  return out;
}

// Restores an experiment from the page's URL query; returns whether one was restored.
export function restoreFromUrl() {
  const params = new URLSearchParams(location.search);
  if ([...params.keys()].length === 0) return false;
  const compare = params.get("compare");
  params.delete("compare");
  try {
    const json = queryToConfig(params.toString());
    const config = JSON.parse(json);
    const first = describe(config).controller;
    const controllers = [first, ...(compare !== null ? compareList(compare, first) : [])];
    const problems = checkWork(config);
    if (problems.length) throw new Error(problems[0].message);
    setForm(config, controllers);
    page.shared = config;
    page.base = config;
    // The checkboxes list controllers in a fixed order; keep the shared one first.
    page.sharedOrder = controllers;
    return true;
  } catch (e) {
    showAlert(`This shared link could not be read (${e.message ?? e}); showing the default experiment instead.`);
    return false;
  }
}
