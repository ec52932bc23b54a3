"use strict";
// Calibration wizard: still -> rotate (live coverage) -> N-pose (countdown) -> T-pose (optional)
// -> walk -> result (quality per node) -> accept / redo; the quick calibration skips the rotate
// and T-pose steps (the server keeps the magnetometer calibration in force). Every refusal of the
// server is shown as the instruction it is.
(() => {
  const { api, el, fmt, show } = imucap;
  const $ = id => document.getElementById(id);
  const ORDER = ["still", "rotate", "npose", "tpose", "walk"];
  const INFO = {
    still: { title: "Stand still", say: "Stand completely still.", detail: "Measures each gyroscope's bias. Do not move at all (or lay the nodes on a table).", lead: 3 },
    rotate: { title: "Turn every node around", say: "Turn each node slowly through all directions.", detail: "For the magnetometers; away from metal (a figure of eight in each hand). The maps below fill as each node sees the field from more sides.", lead: 3 },
    npose: { title: "N-pose", say: "Stand in the N-pose and hold still.", detail: "Upright, arms hanging, palms on the thighs, feet parallel, looking ahead. Hold still until the count ends.", lead: 3 },
    tpose: { title: "T-pose (optional)", say: "Arms out sideways, palms down; hold.", detail: "Arms sideways to horizontal, palms down. Improves the arm nodes' alignment; skip it if the actor cannot.", lead: 3, optional: true },
    walk: { title: "A few steps forward", say: "Walk 4-6 steps straight ahead.", detail: "Stand still a second, walk 4-6 steps straight ahead, stand still again. Gives the actor's forward direction.", lead: 3, optional: true },
  };
  let status = null, current = null, runTimer = null, facingGiven = false, skipped = new Set(), quick = false;

  function panel(name) {
    for (const p of ["intro", "step", "result", "accepted"]) $(p).hidden = p !== name;
    $("cancel").hidden = !(name === "step" || name === "result");
    document.body.dataset.phase = name === "step" ? current : name;
  }

  function chips() {
    const st = status ? status.steps : {};
    $("chips").replaceChildren(...ORDER.map((s, i) => el("span", {
      class: s === current ? "now" : st[s] && st[s].state === "done" ? "done" : st[s] && st[s].state === "refused" ? "refused" : "",
      "data-step": s }, `${i + 1}. ${INFO[s].title.replace(" (optional)", "")}${skipped.has(s) ? " (skipped)" : ""}`)),
      el("span", { class: document.body.dataset.phase === "result" ? "now" : "" }, "Result"));
  }

  function err(e, extra = []) {
    if (e.status === 401) return;
    show("message", "warn", el("strong", {}, "What to do: "), e.message, ...extra);
  }

  async function refreshStatus() { status = await api("/api/calibration"); facingGiven = status.facing_deg !== null; return status; }

  function nextStep() {
    for (const s of ORDER) {
      const st = status.steps[s];
      if (skipped.has(s)) continue;
      if (!st || st.state !== "done") return s;
    }
    return null;
  }

  function showStep(s) {
    current = s; panel("step"); chips();
    const i = INFO[s];
    $("step-title").textContent = `${ORDER.indexOf(s) + 1}. ${i.title}`;
    $("step-instruction").textContent = i.say;
    $("step-detail").textContent = i.detail;
    $("step-ready").hidden = false; $("step-run").hidden = true;
    $("step-skip").hidden = !(i.optional);
    $("step-go").textContent = status.steps[s] && status.steps[s].state === "refused" ? "Try again" : "Start";
    $("coverage").hidden = true;
    const st = status.steps[s];
    if (st && st.state === "refused") err({ message: st.refused.message });
  }

  async function go() {
    const s = current;
    show("message", "info");
    try {
      if (status.steps[s]) { await api(`/api/calibration/redo?step=${s}`, { method: "POST" }); }
    } catch (e) { err(e); return; }
    $("step-ready").hidden = true; $("step-run").hidden = false;
    $("step-bar").style.width = "0";
    for (let n = INFO[s].lead; n > 0; n--) {               // get ready
      $("step-count").textContent = String(n);
      $("step-progress-text").textContent = "get ready: " + INFO[s].say.toLowerCase();
      await new Promise(r => setTimeout(r, 1000));
      if (current !== s) return;
    }
    try { await api(`/api/calibration/step/${s}`, { method: "POST", body: {} }); }
    catch (e) { err(e); $("step-ready").hidden = false; $("step-run").hidden = true; return; }
    monitor(s);
  }

  function monitor(s) {
    $("step-ready").hidden = true; $("step-run").hidden = false;
    const cov = s === "rotate" ? coverage() : null;
    if (runTimer && runTimer.id) clearTimeout(runTimer.id);
    const me = runTimer = {};  // one poll chain per monitored step: a late answer never acts twice
    const again = () => { if (runTimer === me) me.id = setTimeout(tickStep, 200); };
    async function tickStep() {
      if (runTimer !== me) return;
      let st;
      try { st = await api(`/api/calibration/step/${s}`); } catch (e) { again(); return; }
      if (runTimer !== me) return;
      if (cov) cov.tick();
      const left = st.duration_s * (1 - st.progress);
      $("step-bar").style.width = (100 * st.progress).toFixed(1) + "%";
      $("step-count").textContent = st.progress <= 0 ? "..." : (s === "npose" || s === "tpose" || s === "still" ? "hold " : "") + left.toFixed(1) + " s";
      $("step-progress-text").textContent = st.progress <= 0 ? "starting: " + st.instruction : st.instruction;
      if (st.state === "capturing") { again(); return; }
      runTimer = null;
      await refreshStatus();
      if (st.state === "refused") { showStep(s); return; }
      show("message", "ok", `\u2713 ${INFO[s].title.replace(" (optional)", "")}: done. ${stepQuality(s, st.quality)}`);
      if (cov) cov.final(st.quality);
      const n = nextStep();
      if (n) setTimeout(() => { if (runTimer === null && current === s) showStep(n); }, cov ? 1500 : 0); else result();
    }
    tickStep();
  }

  function stepQuality(s, q) {
    if (!q) return "";
    if (s === "still" && q.noise_deg_s) return `Gyro noise at most ${fmt.num(Math.max(...q.noise_deg_s), 2)} deg/s.`;
    if (s === "rotate") { const c = Object.values(q).map(v => v.coverage); return `Magnetometer coverage ${fmt.pct(Math.min(...c))} to ${fmt.pct(Math.max(...c))}.`; }
    return "";
  }

  // Live coverage: each node's field direction (centred by its running min/max) on a 12 x 6
  // equal-area grid of the sphere, drawn as a map; polled from /api/nodes.
  function coverage() {
    const box = $("coverage"); box.hidden = false; box.replaceChildren();
    const nodes = {};
    const AZ = 12, EL = 6;
    function cell(v) {
      const az = Math.atan2(v[1], v[0]), z = Math.max(-1, Math.min(1, v[2]));
      const i = Math.min(AZ - 1, Math.floor((az + Math.PI) / (2 * Math.PI) * AZ));
      const j = Math.min(EL - 1, Math.floor((z + 1) / 2 * EL));
      return j * AZ + i;
    }
    function draw(n) {
      const c = n.canvas, g = c.getContext("2d"), w = c.width / AZ, h = c.height / EL;
      g.clearRect(0, 0, c.width, c.height);
      for (let j = 0; j < EL; j++) for (let i = 0; i < AZ; i++) {
        g.fillStyle = n.cells.has(j * AZ + i) ? "#1a7f37" : "#dde1e8";
        g.fillRect(i * w + 1, (EL - 1 - j) * h + 1, w - 2, h - 2);
      }
      n.label.textContent = `${n.name}: ${fmt.pct(n.cells.size / (AZ * EL))}` + (n.final !== undefined ? ` (fit ${fmt.pct(n.final)})` : "");
    }
    return {
      async tick() {
        let list; try { list = await api("/api/nodes"); } catch (e) { return; }
        for (const d of list) {
          if (!d.segment || !d.last_mag) continue;
          let n = nodes[d.segment];
          if (!n) {
            const canvas = el("canvas", { width: 120, height: 60 }), label = el("figcaption", {});
            box.append(el("figure", { "data-segment": d.segment }, canvas, label));
            n = nodes[d.segment] = { name: d.segment, canvas, label, cells: new Set(), lo: [...d.last_mag], hi: [...d.last_mag] };
          }
          const m = d.last_mag;
          for (let k = 0; k < 3; k++) { n.lo[k] = Math.min(n.lo[k], m[k]); n.hi[k] = Math.max(n.hi[k], m[k]); }
          const c = [0, 1, 2].map(k => m[k] - (n.hi[k] - n.lo[k] > 20 ? (n.hi[k] + n.lo[k]) / 2 : 0));
          const r = Math.hypot(...c);
          if (r > 1) n.cells.add(cell(c.map(x => x / r)));
          draw(n);
        }
      },
      final(q) { for (const [s, v] of Object.entries(q || {})) if (nodes[s]) { nodes[s].final = v.coverage; draw(nodes[s]); } },
    };
  }

  async function result() {
    current = null; panel("result"); chips();
    $("result-rows").replaceChildren(el("tr", {}, el("td", { colspan: 6, class: "muted" }, "computing...")));
    $("accept").disabled = true;
    let r;
    try { r = await api("/api/calibration/result", { method: "POST" }); }
    catch (e) {
      $("result-rows").replaceChildren();
      const d = e.detail || {};
      const step = typeof d === "object" && d.step ? d.step : null;
      const redo = step && INFO[step] ? [" ", el("button", { class: "primary", onclick: () => { skipped.delete(step); redoStep(step); } }, `Redo: ${INFO[step].title}`)] : [];
      if (!step && /walk/.test(e.message)) { skipped.delete("walk"); redo.push(" ", el("button", { class: "primary", onclick: () => redoStep("walk") }, "Do the walk")); }
      err(e, redo);
      $("result-summary").textContent = "The calibration was refused.";
      return;
    }
    show("message", "info");
    const q = r.quality, segs = r.nodes, rows = [];
    let worst = "ok";
    segs.forEach((s, i) => {
      const noise = q.gyro_bias && q.gyro_bias.noise_deg_s ? q.gyro_bias.noise_deg_s[i] : null;
      const cov = q.magnetometer && q.magnetometer.coverage ? q.magnetometer.coverage[i] : null;
      const mot = q.npose && q.npose.motion_deg ? q.npose.motion_deg[i] : null;
      const tilt = q.npose && q.npose.tilt_correction_deg ? q.npose.tilt_correction_deg[i] : null;
      let v = "ok";
      if ((cov !== null && cov < 0.5) || (mot !== null && mot > 2) || (tilt !== null && tilt > 10) || (noise !== null && noise > 1)) v = "warn";
      if ((mot !== null && mot > 5) || (tilt !== null && tilt > 25)) v = "bad";
      if (v === "bad" || (v === "warn" && worst === "ok")) worst = v;
      rows.push(el("tr", { "data-segment": s }, el("td", {}, s),
        el("td", { class: "num" }, noise === null ? "-" : fmt.num(noise, 2)),
        el("td", { class: "num" }, cov === null ? "-" : fmt.num(100 * cov, 0)),
        el("td", { class: "num" }, mot === null ? "-" : fmt.num(mot, 2)),
        el("td", { class: "num" }, tilt === null ? "-" : fmt.num(tilt, 1)),
        el("td", {}, el("span", { class: "pill " + v }, v === "ok" ? "good" : v === "warn" ? "fair" : "poor"))));
    });
    $("result-rows").replaceChildren(...rows);
    const h = "";
    $("result-summary").textContent = (worst === "ok" ? "Every node calibrated well." : worst === "warn" ?
      "Usable; the nodes marked fair could be better (redo their step)." : "Some nodes are poor: redo the N-pose (stand still) or the step they need.") + h;
    legsLine();
    $("accept").disabled = false;
    $("redo-one").replaceChildren(el("option", { value: "" }, "choose..."),
      ...ORDER.filter(s => status.steps[s]).map(s => el("option", { value: s }, INFO[s].title)));
  }

  // what the walk measured of the legs (the walk step's quality.legs; the Actors card can use it)
  async function legsLine() {
    const p = $("result-legs");
    let legs = null;
    try { const w = (await api("/api/calibration")).steps.walk; legs = w && w.quality ? w.quality.legs : null; } catch (e) { /* shown without */ }
    p.hidden = !legs;
    if (!legs) return;
    p.textContent = legs.unavailable ? `Legs: not measured by the walk (${legs.unavailable}).` :
      `Legs measured by the walk: ${fmt.num(legs.leg_m, 3)} ± ${fmt.num(legs.leg_sd_m, 3)} m hip to ankle ` +
      `over ${legs.steps} steps (a height of ${fmt.num(legs.height_m, 2)} m by the ratios); after accepting, ` +
      `the dashboard's Actors card takes them with "From the walk".`;
  }

  async function redoStep(s) {
    try { await api(`/api/calibration/redo?step=${s}`, { method: "POST" }); await refreshStatus(); }
    catch (e) { err(e); return; }
    show("message", "info"); showStep(s);
  }

  async function begin(quickly) {
    show("message", "info");
    const body = { name: $("cal-name").value.trim() || "calibration" };
    const actor = imucap.actor.current();  // the actor picker's choice; none listed: the first suit that sends
    if (actor !== null) body.actor = actor;
    const f = $("facing").value.trim();
    if (f !== "") body.facing_deg = Number(f);
    try { status = await api("/api/calibration/start", { method: "POST", body }); }
    catch (e) {
      if (e.status === 409 && /already running/.test(e.message)) {
        err(e, [" ", el("button", { onclick: resume }, "Continue it"), " ", el("button", { onclick: cancel }, "Cancel it")]);
      } else err(e);
      return;
    }
    quick = quickly; facingGiven = body.facing_deg !== undefined; skipped = new Set(quick ? ["rotate", "tpose"] : []);
    if (facingGiven) skipped.add("walk");
    showStep(nextStep());
  }

  async function resume() {
    await refreshStatus();
    show("message", "info");
    if (status.state === "result") { result(); return; }
    if (status.state !== "capturing") { panel("intro"); chips(); return; }
    if (status.current_step) { current = status.current_step; showStep(current); monitor(current); return; }
    const n = nextStep();
    if (n) showStep(n); else result();
  }

  async function cancel() {
    runTimer = null;
    try { await api("/api/calibration/cancel", { method: "POST" }); } catch (e) { err(e); return; }
    current = null; skipped = new Set(); await refreshStatus(); show("message", "info", "Calibration cancelled; nothing was applied.");
    panel("intro"); chips();
  }

  document.addEventListener("DOMContentLoaded", async () => {
    imucap.actor.bind($("cal-actor"));
    $("begin").addEventListener("click", () => begin(false));
    $("begin-quick").addEventListener("click", () => begin(true));
    $("step-go").addEventListener("click", go);
    $("step-skip").addEventListener("click", () => {
      skipped.add(current); const n = nextStep(); if (n) showStep(n); else result();
    });
    $("cancel").addEventListener("click", cancel);
    $("redo-all").addEventListener("click", async () => {
      try { await api("/api/calibration/redo", { method: "POST" }); await refreshStatus(); } catch (e) { err(e); return; }
      skipped = new Set([...(quick ? ["rotate", "tpose"] : []), ...(facingGiven ? ["walk"] : [])]); showStep("still");
    });
    $("redo-one").addEventListener("change", () => { const s = $("redo-one").value; if (s) redoStep(s); });
    $("accept").addEventListener("click", async () => {
      try { status = await api("/api/calibration/accept", { method: "POST" }); } catch (e) { err(e); return; }
      show("message", "info"); current = null; panel("accepted"); chips();
      try { // what is kept where differs with --demo
        const demo = (await api("/api/health")).demo;
        $("kept-normal").hidden = demo; $("kept-demo").hidden = !demo;
      } catch (e) { /* the normal text stays */ }
    });
    $("again").addEventListener("click", () => { panel("intro"); chips(); });
    try { await refreshStatus(); } catch (e) { return; }
    if (status.state === "capturing" || status.state === "result") resume();
    else { panel("intro"); chips(); }
  });
})();
