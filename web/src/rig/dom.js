// The Rig panel's small helpers for the DOM and its numbers.

export const $ = (id) => document.getElementById(id);

export const fmt = (v, digits = 1) => (Number.isFinite(v) ? v.toFixed(digits) : "—");

// Sets an element's text only when it changed (the panel redraws ten times a second).
export function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

export function element(tag, text, className) {
  const el = document.createElement(tag);
  if (text !== undefined) el.textContent = text;
  if (className) el.className = className;
  return el;
}
