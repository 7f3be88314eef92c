// The lessons on the page (the page's side of ../lessons.js): the menu, a lesson's links
// opened in place, and a lesson's variant set up in the form and run.
import { paperConfig } from "../../pkg/cdcr_wasm.js";
import { applyParams, paramsOf } from "../config.js";
import { worker } from "../boot.js";
import { LESSONS, lessonOf, lessonLink } from "../lessons.js";
import { page, ui, $, showAlert } from "./state.js";
import { setForm } from "./form.js";
import { start } from "./runs.js";

export function buildLessons() {
  $("lesson-list").replaceChildren(...LESSONS.map((lesson) => {
    const li = document.createElement("li");
    const a = document.createElement("a");
    a.href = lessonLink(lesson);
    a.textContent = lesson.title;
    a.dataset.lesson = lesson.id;
    li.append(a);
    return li;
  }));
  // A lesson's links open it here (the address bar shows the link to share).
  document.addEventListener("click", (e) => {
    const a = e.target.closest?.("a[href^='?lesson=']");
    if (!a || e.button !== 0 || e.ctrlKey || e.metaKey || e.shiftKey) return;
    e.preventDefault();
    try {
      const opened = lessonOf(a.getAttribute("href"));
      history.pushState(null, "", a.getAttribute("href"));
      runLesson(opened);
    } catch (error) {
      showAlert(String(error.message ?? error));
    }
  });
}

// Sets the page up for a lesson's variant: the form as the variant says (the paper's
// experiment with the variant's parameters), the lesson's groups of controls open and the
// others folded, explore mode as the lesson wants, and the lesson's text beside Run.
export function openLesson({ lesson, variant, k }) {
  const config = JSON.parse(paperConfig(variant.task, variant.controllers[0], variant.plant, 0n));
  const params = paramsOf(config);
  for (const [key, value] of Object.entries(variant.params)) {
    // `name_times`: the paper's value of `name` times this.
    if (key.endsWith("_times")) params[key.slice(0, -"_times".length)] *= value;
    else params[key] = value;
  }
  applyParams(config, params);
  setForm(config, variant.controllers);
  $("plant").value = variant.plant;
  page.basePlant = variant.plant;
  ui.tickOrder.splice(0, ui.tickOrder.length, ...variant.controllers);
  page.shared = null;
  page.base = null;
  for (const group of document.querySelectorAll("details.group")) group.open = lesson.groups.includes(group.id);
  $("explore").checked = Boolean(lesson.explore);
  $("lesson").hidden = false;
  $("lesson").dataset.lesson = lesson.id;
  $("lesson").dataset.variant = String(k);
  $("lesson-title").textContent = lesson.title;
  $("lesson-text").textContent = lesson.text.replace(/\s+/g, " ").trim();
  $("lesson-variants").replaceChildren(...lesson.variants.flatMap((v, i) => {
    const a = document.createElement("a");
    a.href = lessonLink(lesson, i);
    a.textContent = v.label;
    if (i === k) a.setAttribute("aria-current", "page");
    return i ? [" · ", a] : [a];
  }));
  $("lesson-menu").open = false;
  page.lesson = { id: lesson.id, variant: k };
}

// Opens a lesson's variant and runs it (the swarm lesson: prepares it and takes one step).
export function runLesson(opened) {
  openLesson(opened);
  if (opened.lesson.step) {
    if (start(true)) worker.postMessage({ type: "step", count: 1 });
  } else start(false);
}
