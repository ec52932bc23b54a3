"use strict";
// Dashboard "Actors" card: every actor (suit) with its name, height and segment lengths, edited with
// PUT /api/actors/{id}. A saved change applies to the live figure at once and to later recordings.
(() => {
  const { api, el } = imucap;
  const LABELS = {
    pelvis: "pelvis (hips up to the lumbar joint)", chest: "chest (lumbar joint to the neck)",
    head: "head (neck to the top)", upper_arm: "upper arm (shoulder to elbow)",
    forearm: "forearm (elbow to wrist)", hand: "hand (wrist to middle fingertip)",
    thigh: "thigh (hip to knee)", shank: "shank (knee to ankle)", foot: "foot (heel to toe tip)",
    ankle_height: "ankle height (above the sole)", hip_width: "hip width (between the hip joints)",
    shoulder_width: "shoulder width (between the shoulder joints)",
  };
  let editing = null; // id of the actor whose form is open (kept while the list refreshes)

  const card = el("section", { class: "card", id: "actors" },
    el("div", { class: "row" }, el("h2", { class: "grow" }, "Actors")),
    el("p", { class: "small muted" }, "One actor per suit. Give each its height; measured segment " +
      "lengths (in metres) replace the ones estimated from the height. A saved change moves the live " +
      "figure at once and is recorded with every take from then on."),
    el("div", { id: "actor-list" }, el("p", { class: "muted" }, "no actor yet: switch a suit on")),
    el("p", { id: "actor-status", role: "status" }));

  function input(name, value, placeholder) {
    return el("input", { type: "number", step: "0.001", min: "0", name, value: value === undefined ? "" : value,
      placeholder: placeholder || "", "aria-label": name, inputmode: "decimal" });
  }

  function form(a) {
    const rows = Object.keys(a.all_segment_lengths_m).map(k => el("tr", {},
      el("td", {}, LABELS[k] || k),
      el("td", { class: "num" }, input("len-" + k, a.segment_lengths_m[k],
        a.all_segment_lengths_m[k].toFixed(3)))));
    const save = el("button", { class: "primary", type: "submit" }, "Save");
    const cancel = el("button", { type: "button", onclick: () => { editing = null; refresh(); } }, "Cancel");
    const guess = el("button", { type: "button", class: "estimate", title: "fill the empty lengths from the height " +
      "(or the height from the lengths entered): POST /api/actors/{id}/estimate; nothing is saved until Save",
      onclick: ev => estimate(ev.target.form, a.id, false) }, "Estimate the empty ones");
    const walk = el("button", { type: "button", class: "estimate-walk", title: "the height from the legs the " +
      "calibration walk measured (the wizard's walk step), the empty lengths from it: POST /api/actors/{id}/estimate " +
      "with from: walk; nothing is saved until Save",
      onclick: ev => estimate(ev.target.form, a.id, true) }, "From the walk");
    return el("form", { class: "actor-form", "data-actor": a.id, onsubmit: ev => { ev.preventDefault(); submit(ev.target, a.id); } },
      el("div", { class: "row" },
        el("label", {}, "Name ", el("input", { type: "text", name: "name", value: a.name || "", maxlength: "200" })),
        el("label", {}, "Height (m) ", input("height_m", a.height_m))),
      el("p", { class: "small muted" }, "Leave a length empty to estimate it from the height (shown greyed)."),
      el("table", { class: "actor-lengths" }, el("thead", {}, el("tr", {}, el("th", {}, "segment"), el("th", {}, "length (m)"))),
        el("tbody", {}, rows)),
      el("div", { class: "row" }, save, guess, walk, cancel));
  }

  // the server's estimate (not saved): the empty lengths from the height, or the height from the
  // lengths entered; every figure to 1 cm with its spread, since the ratios vary between people
  // fromWalk: the height from the legs the calibration walk measured (the height field is not sent)
  async function estimate(f, id, fromWalk) {
    const status = document.getElementById("actor-status");
    const lengths = {};
    for (const i of f.querySelectorAll("input[name^=len-]")) if (i.value !== "") lengths[i.name.slice(4)] = Number(i.value);
    const body = { segment_lengths_m: lengths, save: false };
    if (fromWalk) body.from = "walk";
    else if (f.elements.height_m.value !== "") body.height_m = Number(f.elements.height_m.value);
    try {
      const r = await api(`/api/actors/${id}/estimate`, { method: "POST", body });
      for (const k of r.estimated) { const i = f.elements["len-" + k]; if (i) i.value = r.segment_lengths_m[k]; }
      if (r.height_from === "lengths" || r.height_from === "walk") f.elements.height_m.value = r.height_m;
      const from = { given: "the height entered", lengths: "the lengths entered", current: "the actor's height",
        walk: "the legs the calibration walk measured" }[r.height_from];
      const legs = r.walk ? ` (legs ${r.walk.legs.leg_m.toFixed(3)} ± ${r.walk.legs.leg_sd_m.toFixed(3)} m over ` +
        `${r.walk.legs.steps} steps)` : "";
      status.textContent = `Estimated ${r.estimated.length} length(s) from ${from}${legs}` +
        (r.height_from !== "given" && r.height_from !== "current" ? `, height ${r.height_m} ± ${r.uncertainty_m.height_m} m` : "") +
        (r.walk ? ", the rest by the ratios" : ", each ±5 % (people of one height differ)") + ": check them, then Save.";
      status.className = "";
    } catch (e) {
      status.textContent = "No estimate: " + e.message;
      status.className = "error";
    }
  }

  function line(a) {
    const given = Object.keys(a.segment_lengths_m);
    return el("div", { class: "row actor", "data-actor": a.id },
      el("span", { class: "grow" }, el("strong", {}, a.name || `actor ${a.id}`),
        ` \u00b7 suit ${a.id} \u00b7 ${a.height_m.toFixed(2)} m`,
        given.length ? ` \u00b7 measured: ${given.join(", ")}` : " \u00b7 lengths from the height",
        a.live ? "" : " \u00b7 not sending"),
      el("button", { type: "button", class: "edit", onclick: () => { editing = a.id; refresh(); } }, "Edit"));
  }

  async function submit(f, id) {
    const status = document.getElementById("actor-status");
    const lengths = {};
    for (const i of f.querySelectorAll("input[name^=len-]")) if (i.value !== "") lengths[i.name.slice(4)] = Number(i.value);
    const body = { name: f.elements.name.value.trim() || null, segment_lengths_m: lengths };
    if (f.elements.height_m.value !== "") body.height_m = Number(f.elements.height_m.value);
    try {
      await api(`/api/actors/${id}`, { method: "PUT", body });
      editing = null;
      status.textContent = "Saved: the figure uses the new proportions.";
      status.className = "";
    } catch (e) {
      status.textContent = "Not saved: " + e.message;
      status.className = "error";
    }
    refresh();
  }

  async function refresh() {
    let actors;
    try { actors = (await api("/api/actors")).actors; } catch (e) { return; }
    const box = document.getElementById("actor-list");
    if (!actors.length) { box.replaceChildren(el("p", { class: "muted" }, "no actor yet: switch a suit on")); return; }
    if (editing !== null && box.querySelector(`form[data-actor="${editing}"]`)) return; // keep what is being typed
    box.replaceChildren(...actors.map(a => a.id === editing ? form(a) : line(a)));
  }

  document.addEventListener("DOMContentLoaded", () => {
    const main = document.querySelector("main");
    const after = document.getElementById("resets");
    if (after) after.after(card); else main.append(card);
    refresh();
    setInterval(refresh, 3000);
  });
})();
