// imucap pages: shared helpers (no library). Every page includes this file, then its own script.
"use strict";

const imucap = (() => {
  const PAGES = [
    ["index.html", "Dashboard"], ["wizard.html", "Calibrate"], ["record.html", "Record"],
    ["sessions.html", "Sessions"], ["assign.html", "Trackers"], ["body.html", "Body 3D"], ["hand.html", "Hand 3D"],
    ["traces.html", "Traces"], ["angles.html", "Joint angles"], ["streams.html", "Streaming"],
  ];

  // The token came in the URL once; the server has set its cookie: take it out of the address bar
  // (so it is not bookmarked, shared or shown on screen).
  // Any spelling the server accepts (?token=, ?%74oken=) is a "token" key once decoded.
  {
    const u = new URL(location.href);
    const keys = [...u.searchParams.keys()].filter(k => k.trim().toLowerCase() === "token");
    if (keys.length) {
      keys.forEach(k => u.searchParams.delete(k));
      history.replaceState(history.state, "", u.pathname + u.search + u.hash);
    }
  }

  function el(tag, attrs = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") e.className = v;
      else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
      else if (k === "text") e.textContent = v;
      else e.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children.flat()) if (c !== null && c !== undefined) e.append(c.nodeType ? c : String(c));
    return e;
  }

  function header() {
    const here = location.pathname.split("/").pop() || "index.html";
    const nav = el("nav", {}, PAGES.map(([href, label]) =>
      el("a", { href, class: href === here ? "here" : null }, label)));
    const conn = el("span", { class: "conn", id: "conn" }, "connecting");
    document.body.prepend(el("header", { class: "top" }, el("span", { class: "brand" }, "imucap"), nav, conn),
      el("div", { id: "token-banner", class: "banner error", hidden: true }));
  }

  function setConn(ok, text) {
    const c = document.getElementById("conn");
    if (c) { c.className = "conn " + (ok ? "ok" : "bad"); c.textContent = text; }
  }

  function tokenNeeded() {
    const b = document.getElementById("token-banner");
    if (!b) return;
    b.hidden = false;
    b.id = "token-banner";
    b.replaceChildren(el("strong", {}, "This server needs its access token. "),
      "Open the address the server printed when it started (the one ending in ?token=...) once in this " +
      "browser; after that every page works. Then reload this page.");
    setConn(false, "no access");
  }

  // The server refused this page (WebSocket close 4403, HTTP 421/403 for its Host or Origin): say why,
  // with the server's own instruction, and stop retrying (retrying cannot help).
  function refused(reason) {
    const b = document.getElementById("token-banner");
    if (!b) return;
    b.hidden = false;
    b.replaceChildren(el("strong", {}, "The server refused this page. "),
      (reason || "This page is not served by the imucap server it talks to.") +
      " Open the imucap pages from the address the server printed when it started.");
    setConn(false, "refused");
  }

  class ApiError extends Error {
    constructor(status, detail) {
      const msg = typeof detail === "string" ? detail : detail && detail.message ? detail.message :
        JSON.stringify(detail);
      super(msg);
      this.status = status;
      this.detail = detail;
    }
  }

  // fetch JSON from the API; throws ApiError with the server's message (its instruction) on errors
  async function api(path, { method = "GET", body, raw = false } = {}) {
    const opts = { method, credentials: "same-origin", headers: { Accept: "application/json" } };
    if (body !== undefined) { opts.body = JSON.stringify(body); opts.headers["Content-Type"] = "application/json"; }
    let r;
    try { r = await fetch(path, opts); } catch (e) {
      setConn(false, "server unreachable");
      throw new ApiError(0, "the server does not answer: is `imucap serve` running?");
    }
    if (r.status === 401) { tokenNeeded(); throw new ApiError(401, "the access token is missing"); }
    if (r.status === 421) {
      const d = await r.json().catch(() => ({}));
      refused(d.detail);
      throw new ApiError(421, d.detail || "the server does not answer to this address");
    }
    const c = document.getElementById("conn");
    if (c && c.textContent === "connecting") setConn(true, "online");
    if (raw) return r;
    const text = await r.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch (e) { data = text; }
    if (!r.ok) {
      let detail = data && data.detail !== undefined ? data.detail : data;
      if (Array.isArray(detail)) detail = detail.map(d => (d.loc || []).slice(1).join(".") + ": " + d.msg).join("; ");
      throw new ApiError(r.status, detail || r.statusText);
    }
    return data;
  }

  // WS /api/live with reconnection. handlers: {pose(msg), status(msg), skeleton(msg), hello(msg)}
  function live(params, handlers) {
    let ws = null, closed = false, delay = 500;
    function open() {
      const proto = location.protocol === "https:" ? "wss:" : "ws:";
      ws = new WebSocket(`${proto}//${location.host}/api/live?${new URLSearchParams(params)}`);
      ws.onopen = () => { delay = 500; setConn(true, "live"); };
      ws.onmessage = ev => {
        let m; try { m = JSON.parse(ev.data); } catch (e) { return; }
        const h = handlers[m.type];
        if (h) h(m);
      };
      ws.onclose = ev => {
        if (closed) return;
        if (ev.code === 4401) { tokenNeeded(); return; }
        if (ev.code === 4403 || ev.code === 4400) { refused(ev.reason); return; }
        setConn(false, "reconnecting");
        setTimeout(open, delay);
        delay = Math.min(delay * 2, 5000);
      };
    }
    open();
    return { close() { closed = true; if (ws) ws.close(); } };
  }

  function show(target, kind, ...content) {
    const b = typeof target === "string" ? document.getElementById(target) : target;
    b.className = "banner " + kind;
    b.replaceChildren(...content);
    b.hidden = content.length === 0;
  }

  const fmt = {
    bytes(n) {
      if (n === null || n === undefined) return "-";
      const u = ["B", "kB", "MB", "GB"]; let i = 0;
      while (n >= 1000 && i < u.length - 1) { n /= 1000; i++; }
      return (i ? n.toFixed(1) : n) + " " + u[i];
    },
    dur(s) {
      if (s === null || s === undefined || isNaN(s)) return "-";
      s = Math.max(0, s);
      const m = Math.floor(s / 60), h = Math.floor(m / 60);
      const ss = (s % 60).toFixed(s < 60 ? 1 : 0).padStart(s < 60 ? 4 : 2, "0");
      return h ? `${h}:${String(m % 60).padStart(2, "0")}:${ss}` : `${m}:${ss}`;
    },
    date(unix) {
      if (!unix) return "-";
      const d = new Date(unix * 1000);
      return d.toLocaleDateString(undefined, { year: "numeric", month: "short", day: "numeric" }) + " " +
        d.toLocaleTimeString(undefined, { hour: "2-digit", minute: "2-digit" });
    },
    pct(x) { return x === null || x === undefined ? "-" : (100 * x).toFixed(x < 0.01 && x > 0 ? 2 : 1) + " %"; },
    num(x, d = 1) { return x === null || x === undefined || isNaN(x) ? "-" : Number(x).toFixed(d); },
  };

  // Line plot on a canvas (device-pixel sharp). series: [{name, color, x: [], y: []}]
  function plot(canvas, series, { xlabel = "", ylabel = "", xmin, xmax, ymin, ymax, marks = [], cursor } = {}) {
    const dpr = window.devicePixelRatio || 1;
    const W = canvas.clientWidth || 600, H = canvas.clientHeight || 260;
    if (canvas.width !== Math.round(W * dpr) || canvas.height !== Math.round(H * dpr)) {
      canvas.width = Math.round(W * dpr); canvas.height = Math.round(H * dpr);
    }
    const g = canvas.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, W, H);
    const L = 52, R = 10, T = 10, B = 34;
    const css = getComputedStyle(canvas), colour = (name, fallback) => css.getPropertyValue(name).trim() || fallback;
    const INK = colour("--ink", "#1d2330"), MUTED = colour("--muted", "#5d6778"), GRID = colour("--grid", "#e3e6ec"),
      MARK = colour("--warn", "#b35900"); // the page's colours (dark mode changes them)
    let x0 = xmin, x1 = xmax, y0 = ymin, y1 = ymax;
    for (const s of series) for (let i = 0; i < s.x.length; i++) {
      const x = s.x[i], y = s.y[i];
      if (!isFinite(y)) continue;
      if (xmin === undefined) { x0 = x0 === undefined ? x : Math.min(x0, x); }
      if (xmax === undefined) { x1 = x1 === undefined ? x : Math.max(x1, x); }
      if (ymin === undefined) { y0 = y0 === undefined ? y : Math.min(y0, y); }
      if (ymax === undefined) { y1 = y1 === undefined ? y : Math.max(y1, y); }
    }
    if (x0 === undefined || x1 === undefined) { x0 = 0; x1 = 1; }
    if (y0 === undefined || y1 === undefined) { y0 = -1; y1 = 1; }
    if (x1 - x0 < 1e-9) x1 = x0 + 1;
    if (y1 - y0 < 1e-9) { y0 -= 1; y1 += 1; }
    const pad = (y1 - y0) * 0.05; y0 -= pad; y1 += pad;
    const X = x => L + (x - x0) / (x1 - x0) * (W - L - R), Y = y => T + (1 - (y - y0) / (y1 - y0)) * (H - T - B);
    g.font = "12px system-ui, sans-serif"; g.fillStyle = MUTED; g.strokeStyle = GRID; g.lineWidth = 1;
    const ticks = (a, b, n) => { const step = Math.pow(10, Math.floor(Math.log10((b - a) / n)));
      const m = [1, 2, 5, 10].find(k => (b - a) / (k * step) <= n) * step; const out = [];
      for (let v = Math.ceil(a / m) * m; v <= b + 1e-9; v += m) out.push(+v.toFixed(10)); return out; };
    g.textAlign = "right"; g.textBaseline = "middle";
    for (const v of ticks(y0, y1, 5)) { g.beginPath(); g.moveTo(L, Y(v)); g.lineTo(W - R, Y(v)); g.stroke(); g.fillText(String(v), L - 4, Y(v)); }
    g.textAlign = "center"; g.textBaseline = "top";
    for (const v of ticks(x0, x1, 8)) { g.beginPath(); g.moveTo(X(v), T); g.lineTo(X(v), H - B); g.stroke(); g.fillText(String(v), X(v), H - B + 4); }
    if (xlabel) { g.fillText(xlabel, (L + W - R) / 2, H - 15); }
    if (ylabel) { g.save(); g.translate(12, (T + H - B) / 2); g.rotate(-Math.PI / 2); g.fillText(ylabel, 0, -6); g.restore(); }
    for (const m of marks) { g.strokeStyle = MARK; g.setLineDash([4, 3]); g.beginPath(); g.moveTo(X(m.x), T); g.lineTo(X(m.x), H - B); g.stroke(); g.setLineDash([]);
      g.fillStyle = MARK; g.textAlign = "left"; g.fillText(m.label || "", X(m.x) + 3, H - B - 16); }
    g.save(); g.beginPath(); g.rect(L, T, W - L - R, H - T - B); g.clip();
    for (const s of series) {
      g.strokeStyle = s.color; g.lineWidth = 1.6; g.beginPath(); let pen = false;
      for (let i = 0; i < s.x.length; i++) {
        const y = s.y[i]; if (!isFinite(y)) { pen = false; continue; }
        if (pen) g.lineTo(X(s.x[i]), Y(y)); else { g.moveTo(X(s.x[i]), Y(y)); pen = true; }
      }
      g.stroke();
    }
    if (cursor !== undefined) { g.strokeStyle = INK; g.beginPath(); g.moveTo(X(cursor), T); g.lineTo(X(cursor), H - B); g.stroke(); }
    g.restore();
    let lx = L + 6;
    g.textAlign = "left"; g.textBaseline = "top";
    for (const s of series) { if (!s.name) continue; g.fillStyle = s.color; g.fillRect(lx, T + 4, 10, 10); g.fillStyle = INK;
      g.fillText(s.name, lx + 13, T + 3); lx += g.measureText(s.name).width + 28; }
  }

  const COLORS = ["#1f6feb", "#e07a1f", "#1a7f37", "#c62828", "#8250df", "#0a7d8c", "#b08800", "#d63384"];

  document.addEventListener("DOMContentLoaded", header);
  return { api, ApiError, live, el, show, fmt, plot, setConn, tokenNeeded, refused, COLORS };
})();
