"use strict";
// Dashboard: every node (segment, rate, loss, battery, calibration and its age, health badges, quiet warning), ingest totals, quick resets.
(() => {
  const { api, live, el, fmt, show } = imucap;
  let health = null;

  function nodeCard(n) {
    const bat = n.status && n.status.battery_mv ? (n.status.battery_mv / 1000).toFixed(2) + " V" : "battery ?";
    const temp = n.status && n.status.temperature_c !== undefined ? fmt.num(n.status.temperature_c, 0) + " \u00b0C" : "";
    const lossy = n.loss > 0.02;
    const state = n.quiet ? el("span", { class: "pill bad" }, "quiet " + (n.silent_s === null ? "" : fmt.num(n.silent_s, 0) + " s"))
      : lossy ? el("span", { class: "pill warn" }, "lossy") : el("span", { class: "pill ok" }, "ok");
    // the node's health (what the filter knows of its sensors), each badge with what to do in its tooltip
    const h = n.health || {}, badges = [];
    const badge = (key, cls, text, tip) => badges.push(el("span", { class: "pill " + cls, title: tip, "data-badge": key }, text));
    if (h.mag_disturbed && h.mag_reference === false) {  // the first seconds: no field to compare with yet
      badge("mag-learning", "", "MAG learning", "The filter is still learning this node's magnetic field (the first seconds " +
        "after it starts sending): the heading follows the gyro until then. If it stays, the field keeps changing around the node.");
    } else if (h.mag_disturbed) {
      const off = [h.mag_norm_dev === null || h.mag_norm_dev === undefined ? "" : `field ${fmt.num(100 * h.mag_norm_dev, 0)} % off its reference`,
        h.mag_dip_dev_deg === null || h.mag_dip_dev_deg === undefined ? "" : `dip ${fmt.num(h.mag_dip_dev_deg, 0)}\u00b0 off`].filter(Boolean).join(", ");
      badge("mag", "warn", "MAG disturbed", `Magnetic disturbance${off ? " (" + off + ")" : ""}: the heading has not been corrected by the ` +
        `magnetometer for ${fmt.num(h.mag_rejected_s, 0)} s. Move away from metal, magnets and electronics; if it stays, ` +
        "recalibrate the magnetometer (the wizard's figure-of-eight step).");
    }
    if (h.rest) badge("rest", "ok", "REST", "At rest: the gyro bias is being measured.");
    if (h.bias_deg_s) {
      const b = Math.hypot(...h.bias_deg_s.map(x => x || 0));
      badge("bias", "", `bias ${fmt.num(b, 2)} \u00b0/s`, `Gyro bias estimate ${fmt.num(b, 2)} \u00b1 ${fmt.num(h.bias_sigma_deg_s, 2)} \u00b0/s ` +
        "(removed from the gyro). It is measured while the node rests: stand still for a few seconds now and then.");
    }
    if (h.drift) badge("drift", "warn", "DRIFT?", `The heading may drift: bias uncertain by \u00b1${fmt.num(h.bias_sigma_deg_s, 2)} \u00b0/s` +
      `, no rest for ${fmt.num((h.no_rest_s || 0) / 60, 0)} min. Stand still for a few seconds, then run a heading reset (H).`);
    if (h.stance !== undefined) badges.push(el("span", { class: "pill " + (h.stance ? "ok" : ""), "data-badge": "stance",
      title: h.stance ? "Foot contact: the root stands on this foot." : "No foot contact: this foot is in the air." }, h.stance ? "\u25cf contact" : "\u25cb air"));
    const age = n.calibration_age_s, stale = age !== null && age !== undefined && age > 2 * 3600;
    const calibrated = age === null || age === undefined ? "calibrated"
      : el("span", { class: stale ? "pill warn" : "", "data-badge": "calibration", title: stale ? "The calibration is over 2 h old: " +
        "straps shift and sensors warm up; run a full reset or the calibration wizard." : "Age of the calibration in force for this suit." },
        `calibrated ${age < 3600 ? fmt.num(age / 60, 0) + " min" : fmt.num(age / 3600, 1) + " h"} ago`);
    return el("div", { class: "node" + (n.quiet ? " quiet" : lossy ? " lossy" : ""), "data-segment": n.segment || "",
      "data-node": `${n.gateway_id}:${n.node}` },
      el("div", { class: "row" }, el("span", { class: "seg grow" }, n.segment || "(no segment)"), state),
      el("div", { class: "meta" }, `node ${n.gateway_id}:${n.node} \u00b7 ${fmt.num(n.rate_hz, 1)} Hz`,
        n.orientation === "tracker" ? " \u00b7 orientation from tracker" : ""),
      el("div", { class: "meta" }, `loss ${fmt.pct(n.loss)} \u00b7 ${bat}${temp ? " \u00b7 " + temp : ""}`),
      el("div", { class: "meta" }, n.calibrated ? calibrated : el("span", { class: "pill warn" }, "not calibrated"),
        n.in_skeleton ? "" : " \u00b7 not in the skeleton", n.saturated ? ` \u00b7 saturated ${n.saturated}` : ""),
      badges.length ? el("div", { class: "meta badges", style: "display:flex;flex-wrap:wrap;gap:4px;margin-top:4px" }, badges) : null);
  }

  function renderNodes(nodes) {
    const box = document.getElementById("nodes");
    document.getElementById("node-count").textContent = nodes.length ? `(${nodes.length})` : "";
    if (!nodes.length) { box.replaceChildren(el("p", { class: "muted" }, "No node has sent anything yet: switch the suit on (or start the server with --demo).")); return; }
    box.replaceChildren(...nodes.map(nodeCard));
    const quiet = nodes.filter(n => n.quiet);
    const w = document.getElementById("quiet-warning");
    w.hidden = quiet.length === 0;
    w.textContent = quiet.length ? `${quiet.length} node(s) went quiet: ${quiet.map(n => n.segment || n.node).join(", ")}. ` +
      "Check their battery and cable; they come back by themselves when they send again." : "";
  }

  function stat(k, v) { return el("div", { class: "stat" }, el("div", { class: "v" }, v), el("div", { class: "k" }, k)); }

  function renderTotals(h, latency) {
    if (!h) return;
    const i = h.ingest, p = h.pipeline, lat = latency || p.latency;
    document.getElementById("totals").replaceChildren(
      stat("packets", i.packets.toLocaleString()), stat("samples", i.samples.toLocaleString()),
      stat("lost samples", i.lost.toLocaleString()), stat("bad packets", i.bad_packets.toLocaleString()),
      stat("poses", p.poses.toLocaleString()), stat("pose latency (median)", fmt.num(lat && lat.median_ms, 1) + " ms"),
      stat("UDP port", h.udp ? h.udp.port : "-"), stat("uptime", fmt.dur(h.uptime_s)));
    document.getElementById("calibration-line").textContent =
      (h.calibration.in_force ? "Calibration in force: " + (h.calibration.source || "yes") : "No calibration in force: run the calibration wizard.") +
      (h.capture && h.capture.active ? ` \u00b7 ${h.capture.kind} running` : "") + (h.demo ? " \u00b7 demo suit" : "");
    // the sessions folder cannot be written: recording is off (the message says what to do)
    const st = h.storage;
    show("storage-warning", "error", ...(st && !st.writable ? [st.message || "The sessions folder is read-only: recording is off."] : []));
  }

  // what ingest and the server dropped, and why (phantom gateways, connection floods)
  function renderDropped(h) {
    let line = document.getElementById("dropped-line");
    if (!line) {
      line = el("p", { id: "dropped-line", class: "muted" });
      document.getElementById("totals").after(line);
    }
    const d = h.ingest.dropped || {}, c = h.connections || {}, parts = [];
    if (d.expired_gateways || d.expired_nodes) parts.push(`forgot ${d.expired_gateways} silent gateway(s) and ${d.expired_nodes} silent node(s)`);
    if (d.over_gateway_cap) parts.push(`${d.over_gateway_cap.toLocaleString()} packet(s) of gateways over the cap`);
    if (d.over_node_cap) parts.push(`${d.over_node_cap.toLocaleString()} node(s) over the per-gateway cap`);
    if (c.ws_refused) parts.push(`${c.ws_refused} live client(s) refused over the cap of ${c.ws_max_clients}`);
    if (c.ws_slow_dropped) parts.push(`${c.ws_slow_dropped} slow live client(s) dropped`);
    if (c.header_timeouts || c.evicted || c.refused) parts.push(`${((c.header_timeouts || 0) + (c.evicted || 0) + (c.refused || 0)).toLocaleString()} stalled or excess connection(s) closed`);
    line.hidden = parts.length === 0;
    line.textContent = parts.length ? "Dropped: " + parts.join("; ") + ". Unknown senders on the network? See docs/reliability.md, \"Attacks and faults\"." : "";
  }

  async function refreshHealth() {
    try { health = await api("/api/health"); renderTotals(health); renderDropped(health); } catch (e) { if (e.status !== 401) show("message", "error", e.message); }
  }

  // ---- quick resets: a 3-s countdown, then POST /api/calibration/reset for the chosen actor ----
  const RESET_WHAT = { heading: "stand still, facing forward", full: "stand still in the N-pose, facing forward",
    mounting: "stand still facing forward, then squat down and up once" };
  let resetting = false;

  async function startReset(kind) {
    if (resetting) return;
    const actor = imucap.actor.current();  // the actor picker's choice (every page shares it)
    if (actor === null) { show("message", "error", "No suit is sending: switch it on before a reset."); return; }
    resetting = true;
    const buttons = document.querySelectorAll("#resets button");
    buttons.forEach(b => { b.disabled = true; });
    const cd = document.getElementById("reset-countdown"), status = document.getElementById("reset-status");
    cd.hidden = false;
    try {
      for (let k = 3; k > 0; k--) {
        cd.textContent = String(k);
        status.textContent = `${kind} reset of suit ${actor} in ${k} s: ${RESET_WHAT[kind]}`;
        await new Promise(r => setTimeout(r, 1000));
      }
      cd.textContent = kind === "mounting" ? "squat" : "hold";
      status.textContent = kind === "mounting" ? "Stand still for a moment, then squat down and up once..." : "Hold still...";
      const r = await api("/api/calibration/reset", { method: "POST", body: { kind, actor } });
      const turns = Object.values(r.heading_change_deg).map(Math.abs);
      status.textContent = `${kind} reset of suit ${r.actor} applied: headings turned by up to ${fmt.num(Math.max(0, ...turns), 1)}\u00b0` +
        (r.nodes ? ` \u00b7 mounting from the squat for ${Object.values(r.nodes).filter(n => n.method === "axis").length} node(s), re-levelled ${Object.values(r.nodes).filter(n => n.method === "level").length}` : "") +
        ". Saved as the calibration in force.";
      refreshHealth();
    } catch (e) {
      status.textContent = "";
      if (e.status !== 401) show("message", "error", e.message);
    } finally {
      cd.hidden = true;
      buttons.forEach(b => { b.disabled = false; });
      resetting = false;
    }
  }

  document.addEventListener("keydown", e => {
    if (e.ctrlKey || e.metaKey || e.altKey || /^(INPUT|TEXTAREA|SELECT)$/.test(e.target.tagName)) return;
    const kind = { h: "heading", f: "full", m: "mounting" }[e.key.toLowerCase()];
    if (kind) { e.preventDefault(); startReset(kind); }
  });

  document.addEventListener("DOMContentLoaded", async () => {
    document.querySelectorAll("#resets button[data-kind]").forEach(b => b.addEventListener("click", () => startReset(b.dataset.kind)));
    imucap.actor.bind(document.getElementById("reset-actor"));  // shows and sets the shared choice
    try { const nodes = await api("/api/nodes"); renderNodes(nodes); } catch (e) { if (e.status !== 401) show("message", "error", e.message); return; }
    refreshHealth();
    setInterval(refreshHealth, 2000);
    live({ rate: 0.5 }, { status: m => { renderNodes(m.nodes); if (health) renderTotals(health, m.latency); } });
  });
})();
