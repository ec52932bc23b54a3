"use strict";
// Assign nodes to body segments (SlimeVR trackers, imucap suits' nodes, x-IMU3 devices): tap a
// segment on the body picture, then tap a node in the list or shake one (the one whose angular
// rate is clearly the largest is picked), confirm. Saved by PUT /api/nodes/{gateway}/{node} (a
// tracker per board, another node per gateway, in place of the segment it announces); DELETE gives
// a node its own segment back. GET /api/nodes gives each node's peak angular rate of the last half
// second (rate_rad_s). The picture shows the actor picker's actor. SlimeVR boards (GET /api/trackers)
// are listed with the actor they are in (all in one by default); PUT /api/trackers/{mac} moves one.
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
  const SHAKE_RAD_S = 1.5;   // a node turning faster than this (its half-second peak) is being moved
  const SHAKE_MARGIN = 2.0;  // ... and at least this many times faster than any other: that one is picked
  const POLL_SHAKE_MS = 250, POLL_IDLE_MS = 1500;

  let nodes = [];                     // GET /api/nodes
  let trackers = { boards: [], actors: {}, new_actor: null };  // GET /api/trackers
  const boardRows = new Map();        // MAC -> the board's row
  let selected = null;                // the segment tapped
  let candidate = null;               // {gateway_id, node, how: "tap"|"shake"}: awaiting the confirm
  let busy = false;
  const rows = new Map();             // "gateway/node" -> the node's row (kept: taps are not lost)

  const keyOf = n => `${n.gateway_id}/${n.node}`;
  const find = c => nodes.find(n => n.gateway_id === c.gateway_id && n.node === c.node);
  // a SlimeVR tracker by its board's MAC (its assignment is kept per board), any other by its gateway
  const name = n => n.mac ? `tracker ${n.sensor ?? n.node} of ${n.mac}` : `node ${n.node} of gateway ${n.gateway_id}`;
  const segLabel = s => LABEL[s] || s;
  const own = n => !n.mac && n.segment && !n.segment_assigned;  // on the segment it announces itself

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

  // the actor the picture shows: the actor picker's, when one of its nodes is listed (else every node)
  function shownActor() {
    const a = imucap.actor.current();
    return a !== null && nodes.some(n => n.gateway_id === a) ? a : null;
  }
  function holders(seg) {
    const a = shownActor();
    return nodes.filter(n => n.segment === seg && (a === null || n.gateway_id === a));
  }

  const actorName = id => {
    const a = imucap.actor.list().find(x => x.id === id);
    return a && a.name ? `${a.name} (actor ${id})` : `actor ${id}`;
  };

  function boardRow(b) {
    let r = boardRows.get(b.mac);
    if (!r) {
      const sel = el("select", { class: "actor", "aria-label": `actor of board ${b.mac}` });
      sel.addEventListener("change", () => moveBoard(b.mac, Number(sel.value)));
      r = el("div", { class: "board", "data-mac": b.mac }, el("span", { class: "label" }), el("span", { class: "small muted" }, "actor"), sel);
      boardRows.set(b.mac, r);
    }
    r.dataset.actor = String(b.actor);
    const segs = b.trackers.map(t => `${t.sensor}: ${t.segment ? segLabel(t.segment) : "none"}`).join(", ");
    r.querySelector(".label").textContent = `board ${b.mac} \u00b7 ${b.trackers.length} tracker(s)${segs ? " (" + segs + ")" : ""}`;
    const sel = r.querySelector("select.actor");
    const ids = [...new Set([...nodes.map(n => n.gateway_id), ...Object.values(trackers.actors), b.actor])].sort((x, y) => x - y);
    const opts = ids.map(id => [String(id), actorName(id)]);
    if (trackers.new_actor !== null && !ids.includes(trackers.new_actor)) opts.push([String(trackers.new_actor), `a new actor (${trackers.new_actor})`]);
    const want = opts.map(o => o.join("\u0000")).join("\u0001");
    if (sel.dataset.options !== want && document.activeElement !== sel) {
      sel.replaceChildren(...opts.map(([v, t]) => el("option", { value: v }, t)));
      sel.dataset.options = want;
    }
    if (document.activeElement !== sel) sel.value = String(b.actor);
    return r;
  }

  function renderBoards() {
    const boards = trackers.boards || [];
    document.getElementById("boards-box").hidden = !boards.length;
    document.getElementById("board-count").textContent = boards.length ? `(${boards.length})` : "";
    const shown = boards.map(boardRow), keep = new Set(shown);
    for (const [k, r] of boardRows) if (!keep.has(r)) boardRows.delete(k);
    document.getElementById("boards").replaceChildren(...shown);
  }

  async function moveBoard(mac, actor) {
    if (busy) return;
    busy = true;
    try {
      trackers = await api(`/api/trackers/${mac}`, { method: "PUT", body: { actor } });
      take(await api("/api/nodes"));
      show("message", "ok", `board ${mac} is in ${actorName(actor)} now: saved, and kept when it reconnects.`);
      imucap.actor.refresh();
    } catch (e) {
      show("message", "error", "Could not move the board: " + e.message);
    } finally {
      busy = false;
      render();
    }
  }

  function renderPicture() {
    for (const e of document.querySelectorAll("svg.body .seg")) {
      const seg = e.dataset.segment, who = holders(seg), names = who.map(name);
      e.classList.toggle("assigned", who.length > 0);
      e.classList.toggle("fixed", who.length > 0 && who.every(own));
      e.classList.toggle("selected", seg === selected);
      e.dataset.tracker = names.join(", ");
      e.querySelector("title").textContent = segLabel(seg) + (names.length ? ": " + names.join(", ") : "");
    }
  }

  function renderStep() {
    const step = document.getElementById("assign-step"), who = selected ? holders(selected) : [];
    document.getElementById("unassign-segment").hidden = !who.length || !!candidate;
    document.getElementById("cancel-segment").hidden = !selected;
    if (!selected) step.textContent = "Tap a segment on the body.";
    else if (candidate) step.textContent = `${segLabel(selected)}: confirm the node.`;
    else step.textContent = `${segLabel(selected)}${who.length ? " (now " + who.map(name).join(", ") + ")" : ""}: ` +
      "shake its tracker or node, or tap it in the list.";
    const box = document.getElementById("confirm"), c = candidate && find(candidate);
    box.hidden = !c;
    if (c) document.getElementById("confirm-text").textContent =
      `${candidate.how === "shake" ? "This one moved: " : ""}put ${name(c)} on the ${segLabel(selected)}?`;
  }

  function row(n) {
    const k = keyOf(n);
    let r = rows.get(k);
    if (!r) {
      const label = el("span", { class: "label" }), meter = el("div", { class: "meter", title: "how fast it turns" }, el("div"));
      const ref = { gateway_id: n.gateway_id, node: n.node };
      const pick = el("button", { class: "pick", onclick: () => tapNode(ref) }, label);
      const unassign = el("button", { class: "unassign", onclick: () => assign(ref, null) }, "Unassign");
      const restore = el("button", { class: "restore", onclick: () => restoreOwn(ref) }, "Its own segment");
      // data-sensor: a tracker's sensor id on its board (data-node: its node id in its actor)
      r = el("div", { class: "tracker", "data-gateway": String(n.gateway_id), "data-node": String(n.node),
        "data-sensor": String(n.sensor ?? n.node), "data-mac": n.mac || "" }, pick, meter, unassign, restore);
      rows.set(k, r);
    }
    r.dataset.segment = n.segment || "";
    r.classList.toggle("has-segment", !!n.segment);
    r.classList.toggle("moving", n.rate_rad_s >= SHAKE_RAD_S);
    r.classList.toggle("candidate", !!candidate && keyOf(candidate) === k);
    const announced = n.segment_assigned && !n.mac ? ` (it says ${n.segment_announced ? segLabel(n.segment_announced) : "none"})` : "";
    r.querySelector(".label").textContent = `${name(n)} \u00b7 ${actorName(n.gateway_id)} \u00b7 ${n.segment ? segLabel(n.segment) : "no segment"}${announced}` +
      (n.quiet ? " \u00b7 quiet" : "");
    r.querySelector(".meter > div").style.width = Math.min(100, 10 * n.rate_rad_s) + "%";
    r.querySelector(".unassign").hidden = !n.segment;
    r.querySelector(".restore").hidden = !!n.mac || !n.segment_assigned;
    return r;
  }

  function renderNodes() {
    const box = document.getElementById("trackers");
    document.getElementById("tracker-count").textContent = nodes.length ? `(${nodes.length})` : "";
    if (!nodes.length) {
      rows.clear();
      box.replaceChildren(el("p", { class: "muted" }, "No node is connected: switch on a suit's gateway or a SlimeVR " +
        "tracker on the same network as this server (trackers find it by themselves on UDP port 6969)."));
      return;
    }
    const shown = nodes.map(row), keep = new Set(shown);
    for (const [k, r] of rows) if (!keep.has(r)) rows.delete(k);
    box.replaceChildren(...shown);
  }

  function render() { renderPicture(); renderStep(); renderBoards(); renderNodes(); }

  // while a segment waits for its node: the one clearly turning fastest is the candidate
  function detectShake() {
    if (!selected || (candidate && candidate.how === "tap")) return;
    const list = [...nodes].sort((a, b) => b.rate_rad_s - a.rate_rad_s);
    if (!list.length || list[0].rate_rad_s < SHAKE_RAD_S) return;
    if (list.length > 1 && list[0].rate_rad_s < SHAKE_MARGIN * list[1].rate_rad_s) return;
    candidate = { gateway_id: list[0].gateway_id, node: list[0].node, how: "shake" };
  }

  function choose(seg) { selected = seg === selected ? null : seg; candidate = null; render(); }

  function tapNode(ref) {
    if (!selected) { show("message", "info", "Tap a segment on the body first, then the tracker or node strapped to it."); return; }
    candidate = { ...ref, how: "tap" };
    render();
  }

  const path = ref => `/api/nodes/${ref.gateway_id}/${ref.node}`;
  function take(list) { nodes = list.map(n => ({ ...n, rate_rad_s: Number(n.rate_rad_s) || 0 })); }

  async function assign(ref, segment) {
    if (busy) return;
    busy = true;
    const who = find(ref) || { ...ref };
    try {
      if (segment) {  // one node per segment of a gateway (an actor): the one there before comes off
        for (const n of holders(segment)) if (n.gateway_id === ref.gateway_id && n.node !== ref.node) {
          take(await api(path(n), { method: "PUT", body: { segment: null } }));
        }
      }
      take(await api(path(ref), { method: "PUT", body: { segment } }));
      show("message", "ok", segment ? `${name(who)} is on the ${segLabel(segment)}: saved, and used again when it reconnects.`
        : `${name(who)} has no segment now.`);
      if (segment) { selected = null; candidate = null; }
    } catch (e) {
      show("message", "error", "Could not save the assignment: " + e.message);
    } finally {
      busy = false;
      render();
    }
  }

  async function restoreOwn(ref) {
    if (busy) return;
    busy = true;
    try {
      take(await api(path(ref), { method: "DELETE" }));
      const n = find(ref);
      show("message", "ok", `${n ? name(n) : "the node"} is on the segment it announces again` +
        (n && n.segment ? ` (${segLabel(n.segment)}).` : "."));
    } catch (e) {
      show("message", "error", "Could not save the assignment: " + e.message);
    } finally {
      busy = false;
      render();
    }
  }

  async function refresh() {
    try {
      take(await api("/api/nodes"));
      if (!busy) trackers = await api("/api/trackers");
      detectShake();
      render();
    } catch (e) {
      if (e.status !== 401 && e.status !== 421) show("message", "error", e.message);
    }
    setTimeout(refresh, selected ? POLL_SHAKE_MS : POLL_IDLE_MS);
  }

  document.addEventListener("DOMContentLoaded", () => {
    picture();
    document.getElementById("confirm-assign").addEventListener("click", () => candidate && assign(candidate, selected));
    document.getElementById("confirm-cancel").addEventListener("click", () => { candidate = null; render(); });
    document.getElementById("cancel-segment").addEventListener("click", () => choose(selected));
    document.getElementById("unassign-segment").addEventListener("click", async () => {
      for (const n of holders(selected)) await assign(n, null);
    });
    imucap.actor.onChange(() => render());  // the picture follows the actor picker
    render();
    refresh();
  });
})();
