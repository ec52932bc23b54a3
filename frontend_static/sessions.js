"use strict";
// Sessions: list (kind, date, duration, size), play back (scrubber, speed), downloads, reprocess, delete;
// take editing (rename, markers, frame steps, timecode, trim) is takes.js.
(() => {
  const { api, el, fmt, show } = imucap;
  const $ = id => document.getElementById(id);
  let sessions = [], playing = null, scrubbing = false, poll = null, rowsActor;

  function stateBadge(s) {
    const cls = s.state === "complete" ? "ok" : s.state === "recording" || s.state === "calibrating" ? "warn" : "bad";
    return s.state === "complete" ? "" : el("span", { class: "pill " + cls, title: s.error || "" }, s.state);
  }

  function row(s) {
    const busy = s.state === "recording" || s.state === "calibrating";
    // the BVH and the CSV frames are one actor's: the actor picker's when the session holds it
    const actor = rowsActor = imucap.actor.current(), has = new Set((s.nodes || []).map(n => n.gateway_id));
    const per = actor !== null && has.has(actor) ? `?actor=${actor}` : "";
    const dl = ["bvh", "csv", "raw", "json", "zip"].map(f =>
      el("a", { class: "button", href: `/api/sessions/${s.id}/download/${f}${f === "bvh" || f === "csv" ? per : ""}`,
        download: "", "data-format": f, title: `download ${f}${per && (f === "bvh" || f === "csv") ? " of actor " + actor : ""}`,
        onclick: download }, f.toUpperCase()));
    return el("tr", { id: "s-" + s.id, "data-id": s.id },
      el("td", {}, el("strong", {}, s.name), " ", stateBadge(s), el("div", { class: "small muted" }, s.id,
        s.parent ? ` \u00b7 from ${s.parent} (${s.fusion && s.fusion.method})` : "",
        s.markers && s.markers.length ? ` \u00b7 ${s.markers.length} marker(s)` : "",
        s.kind === "calibration" ? (s.accepted ? " \u00b7 accepted" : " \u00b7 not accepted") : "")),
      el("td", { class: "info", "data-label": "kind" }, s.kind),
      el("td", { class: "info", "data-label": "date" }, fmt.date(s.created)),
      el("td", { class: "num info", "data-label": "duration" }, fmt.dur(s.duration_s)),
      el("td", { class: "num info", "data-label": "size" }, fmt.bytes(s.size_bytes)),
      el("td", {}, el("div", { class: "actions" },
        el("button", { class: "primary", "data-action": "play", disabled: busy, onclick: () => play(s) }, "\u25B6 Play"),
        el("a", { class: "button", href: `angles.html?id=${encodeURIComponent(s.id)}`, "data-action": "angles" }, "Angles"),
        ...(busy ? [] : dl),
        imucapTakes.renameButton(s, busy, load),
        el("button", { "data-action": "reprocess", disabled: busy, onclick: () => reprocess(s) }, "Reprocess"),
        el("button", { "data-action": "delete", disabled: busy, onclick: () => del(s) }, "Delete"))));
  }

  // A download read here, a piece at a time, so that its progress shows (the server sends the
  // file's size, Content-Length); the browser then saves it under the name the server gives.
  async function download(ev) {
    const a = ev.currentTarget;
    if (!window.ReadableStream || !window.URL || !URL.createObjectURL) return;  // the browser's own download
    ev.preventDefault();
    if (a.dataset.busy) return;
    a.dataset.busy = "1";
    const bar = el("div", { class: "progress download-progress", "data-format": a.dataset.format,
      title: `preparing the ${a.dataset.format} file` }, el("div", {}));
    const label = el("span", { class: "small muted download-label" }, "preparing…");
    a.after(bar, label);
    try {
      const r = await fetch(a.href, { credentials: "same-origin" });
      if (!r.ok) {
        const d = await r.json().catch(() => ({}));
        throw new Error(d.detail || `the server answered ${r.status}`);
      }
      const total = Number(r.headers.get("Content-Length")) || 0;
      const reader = r.body.getReader();
      const parts = [];
      let got = 0;
      for (;;) {
        const { done, value } = await reader.read();
        if (done) break;
        parts.push(value);
        got += value.length;
        bar.firstChild.style.width = total ? `${Math.min(100, (100 * got) / total).toFixed(1)}%` : "100%";
        label.textContent = total ? `${fmt.bytes(got)} of ${fmt.bytes(total)}` : fmt.bytes(got);
      }
      const m = /filename="([^"]+)"/.exec(r.headers.get("Content-Disposition") || "");
      const url = URL.createObjectURL(new Blob(parts, { type: r.headers.get("Content-Type") || "" }));
      const save = el("a", { href: url, download: m ? m[1] : "" });
      document.body.append(save);
      save.click();
      save.remove();
      setTimeout(() => URL.revokeObjectURL(url), 60000);
    } catch (e) {
      show("message", "error", `Download failed: ${e.message}`);
    } finally {
      bar.remove();
      label.remove();
      delete a.dataset.busy;
    }
  }

  async function load() {
    try { sessions = await api("/api/sessions"); } catch (e) { if (e.status !== 401) show("message", "error", e.message); return; }
    $("rows").replaceChildren(...(sessions.length ? sessions.map(row) :
      [el("tr", {}, el("td", { colspan: 6, class: "muted" }, "No sessions yet: make one on the Record page."))]));
    const h = location.hash.slice(1);
    if (h && $("s-" + h)) { $("s-" + h).style.background = "#eaf2ff"; $("s-" + h).scrollIntoView({ block: "center" }); }
  }

  async function importZip() {
    const f = $("import-file").files[0];
    if (!f) { show("message", "error", "Choose a zip file to import first."); return; }
    const bytes = new Uint8Array(await f.arrayBuffer());
    let bin = "";
    for (let i = 0; i < bytes.length; i += 0x8000) bin += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
    try {
      const m = await api("/api/sessions/import", { method: "POST", body: { zip_base64: btoa(bin) } });
      show("message", "ok", `Imported "${m.name}" (${fmt.dur(m.duration_s)}).`);
      location.hash = m.id;
    } catch (e) { show("message", "error", `Import failed: ${e.message}`); }
    load();
  }

  function del(s) {
    $("del-name").textContent = `"${s.name}" (${s.id})`;
    const d = $("confirm-delete");
    d.returnValue = "";
    d.onclose = async () => {
      if (d.returnValue !== "delete") return;
      try { await api(`/api/sessions/${s.id}`, { method: "DELETE" }); show("message", "ok", `Deleted "${s.name}".`); }
      catch (e) { show("message", "error", e.message); }
      load();
    };
    d.showModal();
  }

  function reprocess(s) {
    $("rp-name").textContent = `"${s.name}"`;
    const cal = $("rp-cal");
    cal.replaceChildren(el("option", { value: "" }, "the session's own"),
      ...sessions.filter(c => c.kind === "calibration" && c.accepted).map(c => el("option", { value: c.id }, `${c.name} (${fmt.date(c.created)})`)));
    const d = $("reprocess");
    d.returnValue = "";
    d.onclose = async () => {
      if (d.returnValue !== "go") return;
      const body = { method: $("rp-method").value };
      if (cal.value) body.calibration_session = cal.value;
      try {
        const n = await api(`/api/sessions/${s.id}/reprocess`, { method: "POST", body });
        show("message", "ok", `Made "${n.name}" (${n.id}); the original is unchanged.`);
        location.hash = n.id;
      } catch (e) { show("message", "error", e.message); }
      load();
    };
    d.showModal();
  }

  async function play(s) {
    try {
      const st = await api(`/api/sessions/${s.id}/playback`, { method: "POST", body: { speed: Number($("pb-speed").value), position_s: 0, loop: $("pb-loop").checked } });
      openPlayer(s, st);
    } catch (e) { show("message", "error", e.message); }
  }

  function openPlayer(s, st) {
    playing = s;
    $("player").hidden = false;
    $("pb-name").textContent = s ? `"${s.name}"` : st.session_id;
    $("pb-angles").href = `angles.html?id=${encodeURIComponent(st.session_id)}`;
    if (!$("pb-view").getAttribute("src") && !$("pb-view").dataset.off) {
      const abort = new AbortController();
      fetch("/view/body", { credentials: "same-origin", signal: abort.signal }).then(r => {  // only when the server has the 3D view
        abort.abort();
        if (r.ok) $("pb-view").src = "/view/body"; else { $("pb-view").dataset.off = "1"; $("pb-view").hidden = true; }
      }).catch(() => {});
    }
    imucapTakes.open(s || { id: st.session_id }, load);  // the meta is fetched again there
    render(st);
    clearInterval(poll);
    poll = setInterval(refresh, 250);
    $("player").scrollIntoView({ block: "start" });
  }

  function render(st) {
    if (!st.active) { closePlayer(); return; }
    const scrub = $("pb-scrub");
    scrub.max = String(st.duration_s || 1);
    if (!scrubbing) scrub.value = String(st.position_s);
    $("pb-time").textContent = `${fmt.dur(st.position_s)} / ${fmt.dur(st.duration_s)}` + (st.done ? " (end)" : "");
    $("pb-pause").innerHTML = st.paused || st.done ? "&#9654; Play" : "&#10074;&#10074; Pause";
    $("pb-pause").dataset.paused = st.paused || st.done ? "1" : "";
    if (document.activeElement !== $("pb-speed")) $("pb-speed").value = String(st.speed);
    $("pb-loop").checked = !!st.loop;
    $("player").dataset.position = String(st.position_s);
    imucapTakes.render(st);
  }

  async function refresh() {
    try { render(await api("/api/playback")); } catch (e) { /* keep the last state */ }
  }

  function closePlayer() {
    clearInterval(poll); poll = null; playing = null;
    imucapTakes.close();
    $("player").hidden = true;
    $("pb-view").removeAttribute("src");
  }

  async function change(body) {
    try { render(await api("/api/playback", { method: "PATCH", body })); } catch (e) { show("message", "error", e.message); }
  }

  document.addEventListener("DOMContentLoaded", async () => {
    $("refresh").addEventListener("click", load);
    $("import-go").addEventListener("click", importZip);
    $("pb-stop").addEventListener("click", async () => { await api("/api/playback/stop", { method: "POST" }).catch(() => {}); closePlayer(); });
    $("pb-pause").addEventListener("click", async () => {
      const st = await api("/api/playback").catch(() => null);
      if (st && st.done && playing) { play(playing); return; }  // at the end: play again from the start
      change({ paused: !($("pb-pause").dataset.paused === "1") ? true : false });
    });
    $("pb-loop").addEventListener("change", () => { if (playing) play(playing); });  // the loop is set when a playback starts
    $("pb-speed").addEventListener("change", () => change({ speed: Number($("pb-speed").value) }));
    const scrub = $("pb-scrub");
    scrub.addEventListener("input", () => { scrubbing = true; $("pb-time").textContent = `${fmt.dur(Number(scrub.value))} / ${fmt.dur(Number(scrub.max))}`; });
    scrub.addEventListener("change", async () => { await change({ position_s: Number(scrub.value) }); scrubbing = false; });
    await imucap.actor.refresh();  // the actor picker's first answer: the rows' downloads are the picked actor's
    await load();
    imucap.actor.onChange(a => { if (a !== rowsActor && sessions.length) $("rows").replaceChildren(...sessions.map(row)); });
    const st = await api("/api/playback").catch(() => null);  // a playback already running (another device)
    if (st && st.active) openPlayer(sessions.find(s => s.id === st.session_id), st);
  });
})();
