"use strict";
// Joint angles of a session over time (GET /api/sessions/{id}/joint_angles), on a canvas: the
// actor picker's actor when the session holds it, else the session's first.
(() => {
  const { api, el, plot, show, COLORS } = imucap;
  const $ = id => document.getElementById(id);
  let data = null, chosen = new Set(), marks = [];
  const DEFAULT = /^(knee_l|knee_r|elbow_l|elbow_r)\.flexion/;

  function draw() {
    if (!data) return;
    const t = data.cols[data.head.indexOf("t")];
    const series = [...chosen].map((name, k) => {
      const c = data.cols[data.head.indexOf(name)];
      return { name: name.replace(/_rad$/, ""), color: COLORS[k % COLORS.length], x: t, y: Array.from(c, v => v * 180 / Math.PI) };
    });
    plot($("plot"), series, { xlabel: "time (s)", ylabel: "deg", marks });
  }

  function pickers() {
    const all = data.head.filter(h => h.endsWith("_rad"));
    const seen = new Set(), primary = all.filter(n => { const j = n.split(".")[0]; if (seen.has(j)) return false; seen.add(j); return true; });
    const names = $("all") && $("all").checked ? all : primary.concat(all.filter(n => chosen.has(n) && !primary.includes(n)));
    if (!chosen.size) names.filter(n => DEFAULT.test(n)).forEach(n => chosen.add(n));
    if (!chosen.size) names.slice(0, 4).forEach(n => chosen.add(n));
    $("joints").replaceChildren(...names.map(n => el("label", { class: "pill", style: "min-height:40px;padding:6px 10px" },
      el("input", { type: "checkbox", value: n, checked: chosen.has(n), onchange: e => { e.target.checked ? chosen.add(n) : chosen.delete(n); draw(); } }),
      n.replace(/_rad$/, ""))),
      el("label", { style: "min-height:40px" }, el("input", { type: "checkbox", id: "all", checked: names.length === all.length,
        onchange: pickers }), "all three angles of each joint"));
  }

  async function load(id) {
    show("message", "info", "loading the session's joint angles...");
    data = null; draw();
    try {
      const meta = await api(`/api/sessions/${id}`);
      $("title").textContent = `"${meta.name}"`;
      const want = imucap.actor.current();
      let ja, note = "";
      try { ja = await api(`/api/sessions/${id}/joint_angles?max_points=3000${want === null ? "" : "&actor=" + want}`); }
      catch (e) {
        if (e.status !== 404 || want === null) throw e;  // the session has no such actor: show its first
        ja = await api(`/api/sessions/${id}/joint_angles?max_points=3000`);
        note = `Actor ${want} is not in this session: showing actor ${ja.actor}.`;
      }
      $("title").textContent = `"${meta.name}", actor ${ja.actor}`;
      document.body.dataset.actor = ja.actor;
      marks = (ja.markers || []).map(m => ({ x: m.t_s, label: m.label }));
      const head = ["t"], cols = [ja.t];
      for (const [j, angles] of Object.entries(ja.joints)) for (const [n, v] of Object.entries(angles)) { head.push(`${j}.${n}_rad`); cols.push(v); }
      data = { head, cols };
      show("message", "info", ...(note ? [note] : []));
      pickers(); draw();
      document.body.dataset.loaded = id;
    } catch (e) { if (e.status !== 401) show("message", "error", e.message); }
  }

  document.addEventListener("DOMContentLoaded", async () => {
    let list = [];
    try { list = await api("/api/sessions"); } catch (e) { return; }
    const id = new URLSearchParams(location.search).get("id") || (list.find(s => s.kind !== "calibration") || {}).id;
    $("session").replaceChildren(...list.filter(s => s.state !== "recording" && s.state !== "calibrating")
      .map(s => el("option", { value: s.id }, `${s.name} (${s.kind}, ${s.id})`)));
    if (!id) { show("message", "info", "No session yet: record one first."); return; }
    $("session").value = id;
    $("session").addEventListener("change", () => { history.replaceState(null, "", "?id=" + $("session").value); load($("session").value); });
    window.addEventListener("resize", draw);
    imucap.setConn(true, "session");
    let shown;  // the actor chosen when the session was loaded (none yet): load again when it changes
    imucap.actor.onChange(a => { if (a !== shown) { shown = a; load($("session").value); } });
  });
})();
