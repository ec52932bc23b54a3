"use strict";
// Live traces of one node's gyroscope, accelerometer and magnetometer: every sample as received
// (WS /api/live/samples), drawn on canvases (no library).
(() => {
  const { api, fmt, plot, show, el } = imucap;
  const $ = id => document.getElementById(id);
  const AX = ["x", "y", "z"], COL = ["#c62828", "#1a7f37", "#1f6feb"];
  let buf = { t: [], gyr: [], acc: [], mag: [] }, key = null, paused = false, sock = null, closedOnPurpose = false, dirty = false;

  function draw() {
    const win = Number($("window").value);
    const n = buf.t.length;
    if (!n) { for (const id of ["gyr", "acc", "mag"]) plot($(id), [], { xmin: -win, xmax: 0, xlabel: "s" }); return; }
    const tEnd = buf.t[n - 1];
    let i0 = 0; while (i0 < n && buf.t[i0] < tEnd - win) i0++;
    const x = buf.t.slice(i0).map(t => t - tEnd);
    for (const [id, scale] of [["gyr", 180 / Math.PI], ["acc", 1], ["mag", 1]]) {
      const rows = buf[id].slice(i0);
      plot($(id), AX.map((a, k) => ({ name: a, color: COL[k], x, y: rows.map(r => r[k] * scale) })), { xmin: -win, xmax: 0, xlabel: "s" });
    }
  }

  function connect() {
    if (sock) { closedOnPurpose = true; sock.close(); }
    buf = { t: [], gyr: [], acc: [], mag: [] };
    const [gw, node] = key.split(":");
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}/api/live/samples?gateway=${gw}&node=${node}&rate=20`);
    closedOnPurpose = false;
    sock = ws;
    ws.onopen = () => imucap.setConn(true, "live");
    ws.onmessage = ev => {
      if (paused) return;
      const m = JSON.parse(ev.data);
      if (m.type !== "samples") return;
      for (const k of ["t", "gyr", "acc", "mag"]) buf[k].push(...m[k]);
      const cut = buf.t.length - 6000;  // 60 s at 100 Hz
      if (cut > 0) for (const k of ["t", "gyr", "acc", "mag"]) buf[k].splice(0, cut);
      dirty = true;
    };
    ws.onclose = ev => {
      if (ws !== sock || closedOnPurpose) return;
      if (ev.code === 4401) { imucap.tokenNeeded(); return; }
      if (ev.code === 4403) { imucap.refused(ev.reason); return; }
      imucap.setConn(false, "reconnecting");
      setTimeout(() => { if (ws === sock) connect(); }, 1000);
    };
  }

  async function nodes() {
    let list;
    try { list = await api("/api/nodes"); } catch (e) { if (e.status !== 401) show("message", "error", e.message); return; }
    const sel = $("node");
    if (sel.options.length !== list.length) {
      sel.replaceChildren(...list.map(n => el("option", { value: `${n.gateway_id}:${n.node}` }, `${n.segment || "?"} (node ${n.gateway_id}:${n.node})`)));
      const want = new URLSearchParams(location.search).get("node");
      const m = list.find(n => key === `${n.gateway_id}:${n.node}`) || (want && list.find(n => n.segment === want || `${n.gateway_id}:${n.node}` === want))
        || list.find(n => n.gateway_id === imucap.actor.current());  // else a node of the actor picker's actor
      if (m) sel.value = `${m.gateway_id}:${m.node}`;
    }
    if (!list.length) { show("message", "info", "No node is sending yet."); return; }
    if (sel.value !== key) { key = sel.value; connect(); }
    const n = list.find(n => `${n.gateway_id}:${n.node}` === key);
    if (n && n.quiet) show("message", "warn", `This node is quiet (nothing for ${fmt.num(n.silent_s, 0)} s): check its battery and cable.`);
    else show("message", "info");
  }

  document.addEventListener("DOMContentLoaded", () => {
    $("pause").addEventListener("click", () => { paused = !paused; $("pause").textContent = paused ? "Resume" : "Pause"; });
    $("window").addEventListener("change", draw);
    $("node").addEventListener("change", nodes);
    window.addEventListener("resize", draw);
    nodes();
    setInterval(nodes, 2000);
    (function frame() { if (dirty) { dirty = false; draw(); } requestAnimationFrame(frame); })();
  });
})();
