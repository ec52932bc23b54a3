"use strict";
// Recording: name, start/stop, elapsed time, markers, live node health; downloads when saved.
(() => {
  const { api, live, el, fmt, show } = imucap;
  const $ = id => document.getElementById(id);
  let sessionId = null, t0 = null, markers = [], timer = null;

  function running(id, startedAtMs) {
    sessionId = id; t0 = startedAtMs;
    $("start").hidden = true; $("stop").hidden = false; $("marker").disabled = false; $("name").disabled = true;
    $("rec-state").textContent = "recording"; $("done").hidden = true;
    clearInterval(timer);
    timer = setInterval(() => { $("elapsed").textContent = fmt.dur((Date.now() - t0) / 1000); }, 100);
  }

  function idle() {
    sessionId = null; clearInterval(timer);
    $("start").hidden = false; $("stop").hidden = true; $("marker").disabled = true; $("name").disabled = false;
    $("rec-state").textContent = "not recording";
  }

  function renderMarkers() {
    $("markers").replaceChildren(...markers.map(m => el("li", {}, `${fmt.dur(m.t_s)}  ${m.label || "(marker)"}`)));
  }

  function downloads(id) {
    return ["bvh", "csv", "raw", "json", "zip"].map(f =>
      el("a", { class: "button", href: `/api/sessions/${id}/download/${f}`, download: "", "data-format": f }, f.toUpperCase()));
  }

  async function start() {
    const name = $("name").value.trim() || "recording " + new Date().toLocaleString();
    show("message", "info");
    try {
      const s = await api("/api/sessions", { method: "POST", body: { kind: "recording", name } });
      markers = []; renderMarkers();
      running(s.id, Date.now());
    } catch (e) {
      if (e.status !== 401) show("message", "error", e.message);
    }
  }

  async function stop() {
    if (!sessionId) return;
    const id = sessionId;
    $("stop").disabled = true;
    try {
      const s = await api(`/api/sessions/${id}/stop`, { method: "POST" });
      idle();
      $("elapsed").textContent = fmt.dur(s.duration_s);
      $("done").hidden = false;
      $("done-text").textContent = `"${s.name}": ${fmt.dur(s.duration_s)}, ${s.packets} packets, ${markers.length} marker(s). ` +
        (s.state === "complete" ? "" : `State: ${s.state}. ${s.error || ""}`);
      $("downloads").replaceChildren(...downloads(id), el("a", { class: "button", href: `sessions.html#${id}` }, "Open in sessions"));
    } catch (e) {
      if (e.status !== 401) show("message", "error", e.message);
    } finally { $("stop").disabled = false; }
  }

  async function mark() {
    if (!sessionId) return;
    try {
      const r = await api(`/api/sessions/${sessionId}/markers`, { method: "POST", body: { label: $("marker-label").value.trim() } });
      markers.push(r); markers.sort((a, b) => a.t_s - b.t_s); renderMarkers(); $("marker-label").value = "";
    } catch (e) { if (e.status !== 401) show("message", "error", e.message); }
  }

  function health(nodes) {
    $("nodes").replaceChildren(...(nodes.length ? nodes.map(n => el("div", { class: "node" + (n.quiet ? " quiet" : n.loss > 0.02 ? " lossy" : "") },
      el("div", { class: "seg" }, n.segment || `node ${n.node}`),
      el("div", { class: "meta" }, n.quiet ? "QUIET" : `${fmt.num(n.rate_hz, 0)} Hz \u00b7 loss ${fmt.pct(n.loss)}`))) :
      [el("p", { class: "muted" }, "no node is sending")]));
  }

  function onStatus(m) {
    health(m.nodes);
    const c = m.capture;
    if (c.active && c.kind === "recording") {
      const t = Date.now() - c.duration_s * 1000;
      if (sessionId !== c.session_id) running(c.session_id, t);  // started elsewhere (another phone)
      else if (Math.abs(t - t0) > 1500) t0 = t;               // stay in step with the server's clock
    } else if (sessionId && !c.active) {
      idle();
      if (c.last_error) show("message", "error", "The recording stopped: " + c.last_error);
    }
  }

  document.addEventListener("DOMContentLoaded", () => {
    $("start").addEventListener("click", start);
    $("stop").addEventListener("click", stop);
    $("marker").addEventListener("click", mark);
    $("marker-label").addEventListener("keydown", e => { if (e.key === "Enter") mark(); });
    api("/api/nodes").then(health).catch(() => {});
    live({ rate: 0.5 }, { status: onStatus });
  });
})();
