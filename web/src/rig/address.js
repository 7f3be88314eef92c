// The operator URL the bridge prints is `/?token=…`, a class link `/?code=…` (the class code a
// bridge on the lab network asks viewers for): take both out of the address before the page
// reads its query as a shared experiment (main.js), and so that Share never copies them. The
// code is kept for this tab (sessionStorage), so a reload still connects. Both are taken when
// this module is first imported (main.js imports the Rig panel before it reads its query).
function takeFromAddress(name) {
  const params = new URLSearchParams(location.search);
  const found = params.get(name);
  if (found === null) return "";
  params.delete(name);
  const rest = params.toString();
  history.replaceState(null, "", `${location.pathname}${rest ? `?${rest}` : ""}${location.hash}`);
  return found;
}
export const urlToken = takeFromAddress("token");
const classCode = (() => {
  const code = takeFromAddress("code");
  try {
    if (code) sessionStorage.setItem("cdcr-class-code", code);
    return code || sessionStorage.getItem("cdcr-class-code") || "";
  } catch { return code; }
})();

// A bridge URL with the class code, if there is one.
export function withCode(path) {
  const url = new URL(path, location.href);
  if (classCode) url.searchParams.set("code", classCode);
  return url;
}
