"use strict";
// Take editing on the sessions page: rename, markers on the playback scrubber (click to jump; add,
// move, rename, delete), frame stepping (buttons and the , . keys), the timecode (take time
// hh:mm:ss:ff at the take's rate, and the wall clock from the session's start), trim into a new
// derived session. sessions.js calls open(), render() and close() from its player and puts
// renameButton() in every row; everything else lives here.
const imucapTakes = (() => {
  const { api, el, show } = imucap;
  const $ = id => document.getElementById(id);
  let take = null, status = null, reload = () => {}, trimIn = null, trimOut = null;

  // ---- times ---------------------------------------------------------------------------------
  function rateHz(s) {
    const rates = ((s && s.nodes) || []).map(n => Number(n.rate_hz)).filter(r => r > 0);
    return rates.length ? Math.max(...rates) : 100;
  }

  // take time t (s) as hh:mm:ss:ff, ff the frame within the second at the take's rate
  function timecode(t, hz) {
    t = Math.max(0, t || 0);
    const whole = Math.floor(t + 1e-9), ff = Math.min(Math.ceil(hz) - 1, Math.floor((t - whole) * hz + 1e-6));
    const p = (n, w = 2) => String(n).padStart(w, "0");
    return `${p(Math.floor(whole / 3600))}:${p(Math.floor(whole / 60) % 60)}:${p(whole % 60)}:` +
      p(ff, String(Math.ceil(hz) - 1).length);
  }

  // the wall clock at take time t: the session's start (meta started, s since the epoch) + t
  function wallClock(s, t) {
    if (!s || !s.started) return "";
    const d = new Date((s.started + (t || 0)) * 1000);
    const p = (n, w = 2) => String(n).padStart(w, "0");
    return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}:` +
      `${p(d.getSeconds())}.${p(d.getMilliseconds(), 3)}`;
  }

  const position = () => (status ? Number(status.position_s) || 0 : 0);
  const duration = () => (status && status.duration_s) || (take && take.duration_s) || 0;

  // ---- playback ------------------------------------------------------------------------------
  async function seek(t, paused) {
    const body = { position_s: Math.max(0, Math.min(duration(), t)) };
    if (paused !== undefined) body.paused = paused;
    try { render(await api("/api/playback", { method: "PATCH", body })); } catch (e) { show("message", "error", e.message); }
  }

  // one frame back or on; quick presses add up (each from the last step's target, not yet answered)
  let stepping = null;
  async function step(frames) {
    const target = Math.max(0, Math.min(duration(), (stepping !== null ? stepping : position()) + frames / rateHz(take)));
    stepping = target;
    await seek(target, true);
    if (stepping === target) stepping = null;
  }

  // ---- markers -------------------------------------------------------------------------------
  async function saveMarkers(markers, what) {
    if (!take) return;
    try {
      take = await api(`/api/sessions/${take.id}`, { method: "PATCH", body: { markers } });
      show("message", "ok", what);
      drawMarkers();
      reload();
    } catch (e) { show("message", "error", `Markers not saved: ${e.message}`); }
  }

  const markers = () => ((take && take.markers) || []).map(m => ({ t_s: m.t_s, label: m.label || "" }));

  function addMarker() {
    const label = $("pb-mark-label").value.trim(), t = Math.round(position() * 1000) / 1000;
    $("pb-mark-label").value = "";
    saveMarkers([...markers(), { t_s: t, label }], `Marker "${label || "marker"}" at ${timecode(t, rateHz(take))}.`);
  }

  function editMarker(i, change, what) {
    const list = markers();
    if (change === null) list.splice(i, 1); else Object.assign(list[i], change);
    saveMarkers(list, what);
  }

  function drawMarkers() {
    const bar = $("pb-markers"), list = $("pb-marker-list");
    if (!bar || !list) return;
    const dur = duration() || 1, hz = rateHz(take);
    bar.replaceChildren(...markers().map(m => el("button", {
      class: "marker", style: `left:${(100 * Math.min(1, m.t_s / dur)).toFixed(3)}%`, "data-t": m.t_s,
      title: `${m.label || "marker"} at ${timecode(m.t_s, hz)}: click to jump`, onclick: () => seek(m.t_s),
    }, m.label || "\u25C6")));
    list.replaceChildren(...markers().map((m, i) => el("li", { "data-t": m.t_s },
      el("button", { class: "tc", title: "jump here", onclick: () => seek(m.t_s) }, timecode(m.t_s, hz)), " ",
      el("input", { type: "text", value: m.label, "aria-label": "marker label", maxlength: 200,
        onchange: e => editMarker(i, { label: e.target.value }, "Marker renamed.") }),
      el("button", { "data-action": "move", title: "move this marker to the player's position",
        onclick: () => editMarker(i, { t_s: Math.round(position() * 1000) / 1000 }, "Marker moved.") }, "Move here"),
      el("button", { "data-action": "delete-marker", onclick: () => editMarker(i, null, "Marker deleted.") }, "Delete"))));
  }

  // ---- trim ----------------------------------------------------------------------------------
  function drawTrim() {
    const hz = rateHz(take);
    $("pb-span").textContent = `${timecode(trimIn, hz)} \u2013 ${timecode(trimOut, hz)}`;
    $("pb-trim").disabled = !(trimOut > trimIn);
  }

  async function trim() {
    if (!take) return;
    try {
      const n = await api(`/api/sessions/${take.id}/trim`, { method: "POST", body: { start_s: trimIn, end_s: trimOut } });
      show("message", "ok", `Made "${n.name}" (${n.id}, ${imucap.fmt.dur(n.duration_s)}); the original is unchanged.`);
      location.hash = n.id;
      reload();
    } catch (e) { show("message", "error", `Not trimmed: ${e.message}`); }
  }

  // ---- rename --------------------------------------------------------------------------------
  function rename(s, load) {
    const d = $("rename");
    $("rn-name").value = s.name;
    d.returnValue = "";
    d.onclose = async () => {
      if (d.returnValue !== "go") return;
      try {
        const m = await api(`/api/sessions/${s.id}`, { method: "PATCH", body: { name: $("rn-name").value } });
        show("message", "ok", `Renamed to "${m.name}"; its downloads are named after it.`);
        if (take && take.id === m.id) { take = m; $("pb-name").textContent = `"${m.name}"`; }
      } catch (e) { show("message", "error", `Not renamed: ${e.message}`); }
      load();
    };
    d.showModal();
  }

  // the row's Rename button; load() lists the sessions again
  function renameButton(s, busy, load) {
    return el("button", { "data-action": "rename", disabled: busy, onclick: () => rename(s, load) }, "Rename");
  }

  // ---- the player's hooks --------------------------------------------------------------------
  function open(s, load) {
    take = s || null;
    status = null;
    reload = load || (() => {});
    trimIn = 0;
    trimOut = (s && s.duration_s) || 0;
    if (s) api(`/api/sessions/${s.id}`).then(m => { take = m; drawMarkers(); drawTrim(); }).catch(() => {});
    drawMarkers();
    drawTrim();
  }

  function render(st) {
    const first = !status;
    status = st;
    if (first) drawMarkers();
    if (!trimOut && duration()) { trimOut = duration(); drawTrim(); }
    const t = position();
    $("pb-tc").textContent = timecode(t, rateHz(take));
    $("pb-wall").textContent = wallClock(take, t);
  }

  function close() { take = null; status = null; }

  document.addEventListener("DOMContentLoaded", () => {
    $("pb-prev").addEventListener("click", () => step(-1));
    $("pb-next").addEventListener("click", () => step(1));
    $("pb-mark").addEventListener("click", addMarker);
    $("pb-mark-label").addEventListener("keydown", e => { if (e.key === "Enter") addMarker(); });
    $("pb-in").addEventListener("click", () => { trimIn = position(); if (trimOut <= trimIn) trimOut = duration(); drawTrim(); });
    $("pb-out").addEventListener("click", () => { trimOut = position(); if (trimIn >= trimOut) trimIn = 0; drawTrim(); });
    $("pb-trim").addEventListener("click", trim);
    $("rn-name").addEventListener("keydown", e => { if (e.key === "Enter") { e.preventDefault(); $("rename").close("go"); } });
    document.addEventListener("keydown", e => {  // , and . step one frame back and forth (not while typing)
      if ($("player").hidden || e.ctrlKey || e.metaKey || e.altKey) return;
      const t = e.target;
      if (t && (t.tagName === "TEXTAREA" || t.tagName === "SELECT" || (t.tagName === "INPUT" && t.type !== "range"))) return;
      if (e.key === ",") { e.preventDefault(); step(-1); } else if (e.key === ".") { e.preventDefault(); step(1); }
    });
  });

  return { open, render, close, renameButton, timecode, wallClock };
})();
