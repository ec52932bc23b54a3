"use strict";
// The actor picker every page shares: a select in the top bar listing GET /api/actors, the choice
// remembered in this browser (localStorage "imucap.actor"), so every page acts on the same actor.
// Pages read imucap.actor.current() (the chosen gateway id, or the first actor's, or null when
// there is none), listen with imucap.actor.onChange(fn(id, actor)), and may bind(select) a select
// of their own (the dashboard's resets, the wizard's start) that shows and sets the same choice.
imucap.actor = (() => {
  const { api, el } = imucap;
  const KEY = "imucap.actor";
  let actors = [], chosen = null, refreshing = null, loaded = false;
  const listeners = [], selects = [];

  function stored() {
    try { const v = localStorage.getItem(KEY); return v === null || v === "" ? null : Number(v); } catch (e) { return null; }
  }

  function label(a) {
    return a ? `${a.name || "actor " + a.id} (suit ${a.id})${a.live ? "" : ", not sending"}` : "";
  }

  // the chosen actor if it is listed, else the first one (the choice is kept for when it returns)
  function current() {
    const want = chosen === null ? stored() : chosen;
    if (actors.some(a => a.id === want)) return want;
    return actors.length ? actors[0].id : null;
  }

  function fill(sel) {
    const id = current();
    const have = [...sel.options].map(o => o.value + "\u0000" + o.textContent).join("\u0001");
    const want = actors.map(a => String(a.id) + "\u0000" + label(a)).join("\u0001");
    if (have !== want) {
      sel.replaceChildren(...(actors.length ? actors.map(a => el("option", { value: String(a.id) }, label(a)))
        : [el("option", { value: "" }, "no actor yet")]));
    }
    sel.disabled = actors.length === 0;
    sel.value = id === null ? "" : String(id);
  }

  function changed() {
    selects.forEach(fill);
    const id = current();
    listeners.forEach(fn => { try { fn(id, actors.find(a => a.id === id) || null); } catch (e) { console.error(e); } });
  }

  function choose(id) {
    chosen = id;
    try { localStorage.setItem(KEY, String(id)); } catch (e) { /* private mode: this page keeps it */ }
    changed();
  }

  function bind(sel) {
    if (!sel || selects.includes(sel)) return sel;
    selects.push(sel);
    sel.addEventListener("change", () => { if (sel.value !== "") choose(Number(sel.value)); });
    fill(sel);
    return sel;
  }

  async function refresh() {
    if (refreshing) return refreshing;
    refreshing = (async () => {
      try {
        const got = (await api("/api/actors")).actors;
        const before = JSON.stringify([actors.map(a => [a.id, label(a)]), current()]);
        actors = got;
        if (JSON.stringify([actors.map(a => [a.id, label(a)]), current()]) !== before || !loaded) { loaded = true; changed(); }
      } catch (e) { if (!loaded) { loaded = true; changed(); } }  // the page shows the server's errors itself
      refreshing = null;
    })();
    return refreshing;
  }

  function onChange(fn) { listeners.push(fn); if (loaded) fn(current(), actors.find(a => a.id === current()) || null); }

  // another tab chose another actor: follow it
  window.addEventListener("storage", ev => { if (ev.key === KEY) { chosen = stored(); changed(); } });

  document.addEventListener("DOMContentLoaded", () => {
    const top = document.querySelector("header.top");
    const sel = el("select", { id: "actor-pick", "aria-label": "actor", title: "the actor this page acts on (remembered in this browser)" });
    const box = el("label", { class: "actor-pick" }, el("span", { class: "actor-pick-label" }, "Actor"), sel);
    if (top) top.insertBefore(box, top.querySelector(".conn")); else document.body.prepend(box);
    bind(sel);
    refresh();
    setInterval(refresh, 5000);
    document.addEventListener("visibilitychange", () => { if (!document.hidden) refresh(); });
  });

  return { current, list: () => actors.slice(), onChange, bind, choose, refresh, label };
})();
