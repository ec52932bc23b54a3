"use strict";
// Assign SlimeVR trackers to body segments: tap a segment on the body picture, then tap a tracker
// in the list or shake one (the one whose angular rate is clearly the largest is picked), confirm.
// Saved per board by PUT /api/trackers/{mac}/{sensor}; GET /api/trackers gives each tracker's
// peak angular rate of the last half second (rate_rad_s).
(() => {
  const { api, el, show } = imucap;
  const SVG = "http://www.w3.org/2000/svg";
  // the body segments of fusion/skeleton, drawn facing the viewer (the actor's right on the left):
  // [segment, label, shape, attributes in a 200 x 360 box]
  const BODY = [
    ["head", "head", "circle", { cx: 100, cy: 28, r: 20 }],
    ["chest", "chest", "rect", { x: 74, y: 54, width: 52, height: 70 }],
    ["pelvis", "pelvis", "rect", { x: 74, y: 127, width: 52, height: 34 }],
    ["upper_arm_r", "right upper arm", "rect", { x: 48, y: 56, width: 23, height: 64 }],
    ["forearm_r", "right forearm", "rect", { x: 44, y: 123, width: 23, height: 58 }],
    ["hand_r", "right hand", "rect", { x: 40, y: 184, width: 27, height: 28 }],
    ["upper_arm_l", "left upper arm", "rect", { x: 129, y: 56, width: 23, height: 64 }],
    ["forearm_l", "left forearm", "rect", { x: 133, y: 123, width: 23, height: 58 }],
    ["hand_l", "left hand", "rect", { x: 133, y: 184, width: 27, height: 28 }],
    ["thigh_r", "right thigh", "rect", { x: 74, y: 164, width: 25, height: 76 }],
    ["shank_r", "right shin", "rect", { x: 75, y: 243, width: 23, height: 74 }],
    ["foot_r", "right foot", "rect", { x: 66, y: 320, width: 32, height: 20 }],
    ["thigh_l", "left thigh", "rect", { x: 101, y: 164, width: 25, height: 76 }],
    ["shank_l", "left shin", "rect", { x: 102, y: 243, width: 23, height: 74 }],
    ["foot_l", "left foot", "rect", { x: 102, y: 320, width: 32, height: 20 }],
  ];
  const LABEL = Object.fromEntries(BODY.map(([s, l]) => [s, l]));
  const SHAKE_RAD_S = 1.5;   // a tracker turning faster than this (its half-second peak) is being moved
  const SHAKE_MARGIN = 2.0;  // ... and at least this many times faster than any other: that one is picked
  const POLL_SHAKE_MS = 250, POLL_IDLE_MS = 1500;

  let boards = [], fixed = {};        // fixed: segment -> "node gw:n" of nodes that name their own segment
  let selected = null;                // the segment tapped
  let candidate = null;               // {mac, sensor, how: "tap"|"shake"}: awaiting the confirm
  let busy = false, polls = 0;
  const rows = new Map();             // "mac/sensor" -> the tracker's row (kept: taps are not lost)

  const keyOf = (mac, sensor) => `${mac}/${sensor}`;
  const name = (mac, sensor) => `tracker ${sensor} of ${mac}`;
  const segLabel = s => LABEL[s] || s;
  // every tracker with its board's MAC; rate_rad_s 0 when the server does not say (an older one)
  function allTrackers() {
    return boards.flatMap(b => b.trackers.map(t => ({ ...t, mac: b.mac, rate_rad_s: Number(t.rate_rad_s) || 0 })));
  }

  function picture() {
    const svg = document.createElementNS(SVG, "svg");
    svg.setAttribute("viewBox", "0 0 200 360");
    svg.setAttribute("class", "body");
    svg.setAttribute("role", "group");
    svg.setAttribute("aria-label", "body segments");
    for (const [seg, label, shape, attrs] of BODY) {
      const e = document.createElementNS(SVG, shape);
      for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
      if (shape === "rect") { e.setAttribute("rx", 7); }
      e.setAttribute("class", "seg");
      e.setAttribute("data-segment", seg);
      e.setAttribute("tabindex", "0");
      e.setAttribute("role", "button");
      e.setAttribute("aria-label", label);
      const title = document.createElementNS(SVG, "title");
      title.textContent = label;
      e.append(title);
      e.addEventListener("click", () => choose(seg));
      e.addEventListener("keydown", ev => { if (ev.key === "Enter" || ev.key === " ") { ev.preventDefault(); choose(seg); } });
      svg.append(e);
    }
    for (const [x, t] of [[30, "R"], [170, "L"]]) {
      const e = document.createElementNS(SVG, "text");
      e.setAttribute("x", x); e.setAttribute("y", 20); e.setAttribute("text-anchor", "middle");
      e.textContent = t;
      svg.append(e);
    }
    document.getElementById("body-picture").replaceChildren(svg);
  }

  function holders(seg) { return allTrackers().filter(t => t.segment === seg); }

  function renderPicture() {
    const taken = new Map();
    for (const t of allTrackers()) if (t.segment) taken.set(t.segment, [...(taken.get(t.segment) || []), name(t.mac, t.sensor)]);
    for (const e of document.querySelectorAll("svg.body .seg")) {
      const seg = e.dataset.segment, who = taken.get(seg);
      e.classList.toggle("assigned", !!who);
      e.classList.toggle("fixed", !who && !!fixed[seg]);
      e.classList.toggle("selected", seg === selected);
      e.dataset.tracker = who ? who.join(", ") : "";
      e.querySelector("title").textContent = segLabel(seg) + (who ? ": " + who.join(", ") : fixed[seg] ? ": " + fixed[seg] : "");
    }
  }

  function renderStep() {
    const step = document.getElementById("assign-step"), who = selected ? holders(selected) : [];
    document.getElementById("unassign-segment").hidden = !who.length || !!candidate;
    document.getElementById("cancel-segment").hidden = !selected;
    if (!selected) step.textContent = "Tap a segment on the body.";
    else if (candidate) step.textContent = `${segLabel(selected)}: confirm the tracker.`;
    else step.textContent = `${segLabel(selected)}${who.length ? " (now " + who.map(t => name(t.mac, t.sensor)).join(", ") + ")" : ""}: ` +
      "shake its tracker, or tap it in the list.";
    const box = document.getElementById("confirm");
    box.hidden = !candidate;
    if (candidate) document.getElementById("confirm-text").textContent =
      `${candidate.how === "shake" ? "This one moved: " : ""}put ${name(candidate.mac, candidate.sensor)} on the ${segLabel(selected)}?`;
  }

  function row(t) {
    const k = keyOf(t.mac, t.sensor);
    let r = rows.get(k);
    if (!r) {
      const label = el("span", { class: "label" }), meter = el("div", { class: "meter", title: "how fast it turns" }, el("div"));
      const pick = el("button", { class: "pick", onclick: () => tapTracker(t.mac, t.sensor) }, label);
      const unassign = el("button", { class: "unassign", onclick: () => assign(t.mac, t.sensor, null) }, "Unassign");
      r = el("div", { class: "tracker", "data-mac": t.mac, "data-sensor": String(t.sensor) }, pick, meter, unassign);
      rows.set(k, r);
    }
    r.dataset.segment = t.segment || "";
    r.classList.toggle("has-segment", !!t.segment);
    r.classList.toggle("moving", t.rate_rad_s >= SHAKE_RAD_S);
    r.classList.toggle("candidate", !!candidate && keyOf(candidate.mac, candidate.sensor) === k);
    r.querySelector(".label").textContent = `${name(t.mac, t.sensor)} \u00b7 ${t.segment ? segLabel(t.segment) : "no segment"}` +
      (t.state === 1 ? "" : " \u00b7 not ok");
    r.querySelector(".meter > div").style.width = Math.min(100, 10 * t.rate_rad_s) + "%";
    r.querySelector(".unassign").hidden = !t.segment;
    return r;
  }

  function renderTrackers() {
    const list = allTrackers(), box = document.getElementById("trackers");
    document.getElementById("tracker-count").textContent = list.length ? `(${list.length})` : "";
    if (!list.length) {
      rows.clear();
      box.replaceChildren(el("p", { class: "muted" }, "No SlimeVR tracker is connected: switch one on, on the same network " +
        "as this server (it finds the server by itself on UDP port 6969)."));
      return;
    }
    const shown = list.map(row), keep = new Set(shown);
    for (const [k, r] of rows) if (!keep.has(r)) rows.delete(k);
    box.replaceChildren(...shown);
  }

  function render() { renderPicture(); renderStep(); renderTrackers(); }

  // while a segment waits for its tracker: the one clearly turning fastest is the candidate
  function detectShake() {
    if (!selected || (candidate && candidate.how === "tap")) return;
    const list = allTrackers().sort((a, b) => b.rate_rad_s - a.rate_rad_s);
    if (!list.length || list[0].rate_rad_s < SHAKE_RAD_S) return;
    if (list.length > 1 && list[0].rate_rad_s < SHAKE_MARGIN * list[1].rate_rad_s) return;
    candidate = { mac: list[0].mac, sensor: list[0].sensor, how: "shake" };
  }

  function choose(seg) { selected = seg === selected ? null : seg; candidate = null; render(); }

  function tapTracker(mac, sensor) {
    if (!selected) { show("message", "info", "Tap a segment on the body first, then the tracker strapped to it."); return; }
    candidate = { mac, sensor, how: "tap" };
    render();
  }

  async function assign(mac, sensor, segment) {
    if (busy) return;
    busy = true;
    try {
      if (segment) {  // one tracker per segment of a board (an actor): the one there before comes off
        for (const t of holders(segment)) if (t.mac === mac && t.sensor !== sensor) {
          await api(`/api/trackers/${encodeURIComponent(t.mac)}/${t.sensor}`, { method: "PUT", body: { segment: null } });
        }
      }
      const r = await api(`/api/trackers/${encodeURIComponent(mac)}/${sensor}`, { method: "PUT", body: { segment } });
      boards = r.boards;
      show("message", "ok", segment ? `${name(mac, sensor)} is on the ${segLabel(segment)}: saved, and used again when the board reconnects.`
        : `${name(mac, sensor)} has no segment now.`);
      if (segment) { selected = null; candidate = null; }
    } catch (e) {
      show("message", "error", "Could not save the assignment: " + e.message);
    } finally {
      busy = false;
      render();
    }
  }

  async function refresh() {
    try {
      const r = await api("/api/trackers");
      boards = r.boards;
      if (polls++ % 4 === 0 && !selected) {  // segments named by the nodes themselves
        const slime = new Set(boards.map(b => b.gateway_id));
        fixed = {};
        for (const n of await api("/api/nodes")) if (n.segment && !slime.has(n.gateway_id)) fixed[n.segment] = `node ${n.gateway_id}:${n.node}`;
      }
      detectShake();
      render();
    } catch (e) {
      if (e.status !== 401 && e.status !== 421) show("message", "error", e.message);
    }
    setTimeout(refresh, selected ? POLL_SHAKE_MS : POLL_IDLE_MS);
  }

  document.addEventListener("DOMContentLoaded", () => {
    picture();
    document.getElementById("confirm-assign").addEventListener("click", () => candidate && assign(candidate.mac, candidate.sensor, selected));
    document.getElementById("confirm-cancel").addEventListener("click", () => { candidate = null; render(); });
    document.getElementById("cancel-segment").addEventListener("click", () => choose(selected));
    document.getElementById("unassign-segment").addEventListener("click", async () => {
      for (const t of holders(selected)) await assign(t.mac, t.sensor, null);
    });
    render();
    refresh();
  });
})();
