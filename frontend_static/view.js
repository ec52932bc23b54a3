"use strict";
// Body / hand view pages: the 3D scene (viser, served by the app at /view/body and /view/hand) in a frame.
(() => {
  document.addEventListener("DOMContentLoaded", async () => {
    const f = document.getElementById("view");
    const abort = new AbortController();
    const r = await fetch(f.dataset.src, { credentials: "same-origin", signal: abort.signal }).catch(e => e);
    abort.abort();  // only the status is needed here; the frame loads the page
    if (r instanceof Error) { imucap.show("message", "error", "the server does not answer: is `imucap serve` running?"); return; }
    if (r.status === 401) { imucap.tokenNeeded(); return; }
    if (!r.ok) {
      imucap.show("message", "error", `The 3D view is off on this server (${r.status}): it was started with ` +
        "--no-view, or without the viewer. Restart it with `imucap serve` (without --no-view).");
      f.hidden = true;
      return;
    }
    f.src = f.dataset.src;
    imucap.setConn(true, "3D view");
  });
})();
