"use strict";
// Live traces of one node's gyroscope, accelerometer and magnetometer (canvas, no library).
(() => {
  const { api, fmt, plot, show, el } = imucap;
  const $ = id => document.getElementById(id);
  const AX = ["x", "y", "z"], COL = ["#c62828", "#1a7f37", "#1f6feb"];
  let buf = [], key = null, paused = false, t0 = performance.now();

  function draw() {
    const win = Number($("window").value), now = (performance.now() - t0) / 1000;
    buf = buf.filter(s => s.t > now - 60);
    const shown = buf.filter(s => s.t > now - win);
    for (const [id, f, scale] of [["gyr", "gyr", 180 / Math.PI], ["acc", "acc", 1], ["mag", "mag", 1]]) {
      plot($(id), AX.map((a, k) => ({ name: a, color: COL[k], x: shown.map(s => s.t - now), y: shown.map(s => s[f][k] * scale) })),
        { xmin: -win, xmax: 0, xlabel: "s" });
    }
  }

  async function tick() {
    if (paused) return;
    let nodes;
    try { nodes = await api("/api/nodes"); } catch (e) { if (e.status !== 401) show("message", "error", e.message); return; }
    const sel = $("node");
    const keys = nodes.map(n => `${n.gateway_id}:${n.node}`);
    if (sel.options.length !== nodes.length) {
      sel.replaceChildren(...nodes.map(n => el("option", { value: `${n.gateway_id}:${n.node}` }, `${n.segment || "?"} (node ${n.gateway_id}:${n.node})`)));
      const want = new URLSearchParams(location.search).get("node");
      if (key && keys.includes(key)) sel.value = key; else if (want) { const m = nodes.find(n => n.segment === want || `${n.gateway_id}:${n.node}` === want); if (m) sel.value = `${m.gateway_id}:${m.node}`; }
    }
    if (sel.value !== key) { key = sel.value; buf = []; }
    const n = nodes.find(n => `${n.gateway_id}:${n.node}` === key);
    if (!n || !n.last_gyr) return;
    show("message", n.quiet ? "warn" : "info", ...(n.quiet ? [`This node is quiet (nothing for ${fmt.num(n.silent_s, 0)} s).`] : []));
    if (!buf.length || buf[buf.length - 1].lt !== n.last_t) buf.push({ t: (performance.now() - t0) / 1000, lt: n.last_t, gyr: n.last_gyr, acc: n.last_acc, mag: n.last_mag });
    draw();
  }

  document.addEventListener("DOMContentLoaded", () => {
    $("pause").addEventListener("click", () => { paused = !paused; $("pause").textContent = paused ? "Resume" : "Pause"; });
    $("window").addEventListener("change", draw);
    $("node").addEventListener("change", tick);
    window.addEventListener("resize", draw);
    imucap.setConn(true, "polling");
    tick();
    setInterval(tick, 100);
  });
})();
