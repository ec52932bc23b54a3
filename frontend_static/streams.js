"use strict";
// Streaming: the running VMC / VRChat OSC streams (GET /api/streams, every second), start one
// (POST), stop one (DELETE /api/streams/{id}).
(() => {
  const { api, el, fmt, show } = imucap;
  const $ = id => document.getElementById(id);
  const PORTS = { vmc: 39539, vrchat: 9000 };
  const HELP = {
    vmc: "VMC: every humanoid bone (fingers too when the hands are tracked) in Unity's frame, " +
      "to port 39539 of VSeeFace, VNyan, EVMC4U in Unity or the VMC add-on in Blender.",
    vrchat: "VRChat OSC trackers: hip, chest, feet, knees and elbows, to port 9000 of the " +
      "computer or headset running VRChat (turn OSC on in VRChat's action menu).",
  };
  let timer = null;

  function rateCell(s) {
    const m = s.rate_measured_hz;
    const low = s.sent > 0 && Math.abs(m - s.rate_hz) > 0.15 * s.rate_hz;
    return el("td", { class: "num info", "data-label": "rate" },
      el("span", { "data-field": "rate-measured", class: low ? "pill warn" : null, title: "frames sent a second, last 2 s" },
        fmt.num(m, 1)), ` / ${fmt.num(s.rate_hz, 0)} Hz`);
  }

  // sending (frames went out in the last 2 s), failing (every send refused: no receiver there), or
  // waiting (no pose of its actor yet)
  function state(s) {
    const [cls, text] = s.rate_measured_hz > 0 ? ["ok", "sending"] : s.errors ? ["bad", "failing"] : ["warn", "waiting for poses"];
    return el("span", { class: "pill " + cls, "data-field": "state" }, text);
  }

  function row(s) {
    const actor = s.actor === null ? `first seen${s.following_actor !== null ? ` (${s.following_actor})` : ""}` : String(s.actor);
    return el("tr", { id: "st-" + s.id, "data-id": s.id },
      el("td", {}, el("strong", {}, s.kind === "vmc" ? "VMC" : "VRChat"), " ",
        state(s),
        el("div", { class: "small muted" }, s.id, s.mirror ? " \u00b7 mirrored" : "", s.source !== "live" ? ` \u00b7 ${s.source}` : "")),
      el("td", { class: "info", "data-label": "to", "data-field": "to" }, `${s.host.includes(":") ? `[${s.host}]` : s.host}:${s.port}`),
      el("td", { class: "info", "data-label": "actor" }, actor),
      rateCell(s),
      el("td", { class: "num info", "data-label": "sent", "data-field": "sent",
        title: `${s.datagrams} datagrams` }, `${s.sent}`),
      el("td", { class: "num info", "data-label": "errors", "data-field": "errors", title: s.last_error || "" },
        s.errors ? el("span", { class: "pill bad" }, String(s.errors)) : "0",
        s.last_error ? el("div", { class: "small muted" }, s.last_error) : null),
      el("td", {}, el("button", { "data-action": "remove", onclick: () => remove(s) }, "\u25A0 Stop")));
  }

  async function load() {
    let list;
    try { list = (await api("/api/streams")).streams; } catch (e) {
      if (e.status !== 401) show("message", "error", e.message);
      return;
    }
    $("rows").replaceChildren(...(list.length ? list.map(row) :
      [el("tr", {}, el("td", { colspan: 7, class: "muted", id: "none" }, "No stream is running: start one above."))]));
    $("updated").textContent = "updated " + new Date().toLocaleTimeString();
  }

  async function add(ev) {
    ev.preventDefault();
    const actor = $("actor").value.trim();
    const body = {
      kind: $("kind").value, host: $("host").value.trim(), port: Number($("port").value),
      actor: actor === "" ? null : Number(actor), rate_hz: Number($("rate").value || 60),
      mirror: $("mirror").checked, source: $("source").value,
    };
    $("add-go").disabled = true;
    try {
      const s = await api("/api/streams", { method: "POST", body });
      show("message", "ok", `Streaming ${s.kind === "vmc" ? "VMC" : "VRChat OSC"} to ${s.host}:${s.port} at ${fmt.num(s.rate_hz, 0)} Hz.`);
    } catch (e) {
      if (e.status !== 401) show("message", "error", `The stream did not start: ${e.message}`);
    } finally { $("add-go").disabled = false; }
    load();
  }

  async function remove(s) {
    try {
      await api(`/api/streams/${encodeURIComponent(s.id)}`, { method: "DELETE" });
      show("message", "info", `Stopped the stream to ${s.host}:${s.port}.`);
    } catch (e) { if (e.status !== 401) show("message", "error", e.message); }
    load();
  }

  function kindChanged() {
    const kind = $("kind").value;
    if (Object.values(PORTS).includes(Number($("port").value))) $("port").value = PORTS[kind];
    $("kind-help").textContent = HELP[kind];
  }

  document.addEventListener("DOMContentLoaded", () => {
    $("add").addEventListener("submit", add);
    // the actor field starts at the actor picker's choice (and follows it until typed in)
    $("actor").addEventListener("input", () => { $("actor").dataset.typed = "1"; });
    imucap.actor.onChange(id => { if (!$("actor").dataset.typed) $("actor").value = id === null ? "" : String(id); });
    $("kind").addEventListener("change", kindChanged);
    kindChanged();
    load();
    timer = setInterval(() => { if (!document.hidden) load(); }, 1000);
  });
})();
