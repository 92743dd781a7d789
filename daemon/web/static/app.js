// mowerd-web: plain JavaScript, no build step, nothing fetched from outside.
// One WebSocket (/ws) brings mowerd's status (the web process polls it at a fixed rate);
// every page shows the state and has STOP; each page fills in its own part.
"use strict";

const page = document.body.dataset.page;
const csrf = (document.querySelector('meta[name="csrf"]') || {}).content;
const role = (document.querySelector('meta[name="role"]') || {}).content;
let latest = null;       // the newest status snapshot
let faults = {};         // fault code -> {condition, reaction, reset}
const trail = [];        // [e, n] the machine drove
// [e, n, joined] where the deck ran, one per MOWN_STEP_M; joined: the deck ran since the
// point before (else a run starts here).  The same rule as the web process's poller, which
// sends its copy once when the socket opens; the browser extends it from each snapshot.
const mown = {points: [], path: undefined, deckWasOn: false, deckWidth: 1.2};
const MOWN_STEP_M = 0.2;
const FIX = {0: "no fix", 1: "single", 2: "DGPS", 4: "RTK fixed", 5: "RTK float", 6: "dead reckoning"};

function $(id) { return document.getElementById(id); }
function fmt(v, digits, unit) { return v === null || v === undefined ? "–" : v.toFixed(digits) + (unit || ""); }

function toast(text, bad) {
  const t = $("toast");
  t.textContent = text;
  t.className = bad ? "bad show" : "show";
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => { t.className = ""; }, 6000);
}

async function post(url, body) {
  const opts = {method: "POST", headers: {"X-CSRF-Token": csrf}, credentials: "same-origin"};
  if (body) opts.body = body;
  const r = await fetch(url, opts);
  let doc;
  try { doc = await r.json(); } catch (e) { doc = {ok: false, error: "HTTP " + r.status}; }
  return doc;
}

async function command(cmd) {
  const reply = await post("/api/command/" + cmd);
  const text = reply.ok ? `${cmd}: ${reply.reason || "done"} (${reply.state || ""})` : reply.error;
  toast(text, !reply.ok);
  if ($("command-result")) { $("command-result").textContent = text; $("command-result").className = reply.ok ? "ok" : "error"; }
  return reply;
}

// ---------------------------------------------------------------- live data

function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "trail") {
      trail.length = 0; trail.push(...msg.points);
      Object.assign(mown, {points: msg.mown, path: msg.mown_path, deckWasOn: msg.mown_joined, deckWidth: msg.deck_width_m});
      map.swath.key = "";  // drawn again whole at the next draw
      return;
    }
    latest = msg;
    onStatus(msg);
  };
  ws.onclose = () => { $("link").textContent = "web link lost"; $("link").className = "badge bad"; setTimeout(connect, 1000); };
}

function onStatus(msg) {
  const s = msg.status;
  const link = $("link");
  if (!msg.reachable) {
    link.textContent = "mowerd unreachable"; link.className = "badge bad";
    $("state").textContent = "?"; alerts([`mowerd cannot be reached: ${msg.error}`]);
    return;
  }
  link.textContent = "live"; link.className = "badge ok";
  $("state").textContent = s.state;
  $("state").className = "badge state-" + s.state;
  $("fault").textContent = s.fault !== "NONE" ? `fault ${s.fault}: ${faultWords(s.fault)}` : "";
  const p = s.pose;
  if (p) {
    const last = trail[trail.length - 1];
    if (!last || Math.hypot(last[0] - p.e_m, last[1] - p.n_m) >= 0.05) trail.push([p.e_m, p.n_m]);
  }
  extendMown(s);
  alerts(alertsOf(s));
  if (page === "status") showStatus(s);
  if (page === "map" || page === "paths") map.draw();
  if (page === "map") {
    $("pose-text").textContent = p ? `e ${p.e_m.toFixed(2)} m, n ${p.n_m.toFixed(2)} m, heading ${p.heading_deg.toFixed(1)}°` : "no pose";
    $("progress-text").textContent = s.progress !== null ? `progress ${(100 * s.progress).toFixed(1)} %, xte ${fmt(s.xte_m, 3, " m")}` : "";
    $("coverage-text").textContent = coverageText(s.coverage);
  }
  if (map.pathId !== s.active_path_id) map.loadActive(s.active_path_id);
}

function extendMown(s) {
  if (s.active_path_id !== mown.path) { Object.assign(mown, {points: [], path: s.active_path_id, deckWasOn: false}); map.swath.key = ""; }
  const p = s.pose, pts = mown.points;
  if (!p || !s.deck_on) { mown.deckWasOn = false; return; }
  if (!mown.deckWasOn) pts.push([p.e_m, p.n_m, 0]);
  else {
    const last = pts[pts.length - 1];
    if (Math.hypot(last[0] - p.e_m, last[1] - p.n_m) >= MOWN_STEP_M) { pts.push([p.e_m, p.n_m, 1]); map.swath.chord(pts.length - 1); }
  }
  mown.deckWasOn = true;
}

// The live coverage of a coverage mission's run (mowerd's coverage process), with its age.
function coverageText(c) {
  if (!c || c.state === "none") return "";
  if (c.state === "unavailable") return `coverage not measured: ${c.error}`;
  return `coverage ${fmt(c.coverage_pct, 2, " %")} of ${fmt(c.mowable_m2, 0, " m²")}, ${fmt(c.mown_m2, 1, " m²")} mown, overlap ${fmt(c.overlap_pct, 1, " %")}` +
    (c.age_s === null ? ", no sample yet" : `, ${c.age_s.toFixed(1)} s old`) + (c.state === "ended" ? " (run ended)" : "");
}

function faultWords(code) { return faults[code] ? faults[code].condition : ""; }

function linkProblems(s) {
  return s.gnss && !s.gnss.connected ? ["GNSS port not connected"] : [];
}

function linkCounts(s) {  // per CAN message: frames good, bad CRC, counter jumps, times stale
  const links = ((s.counters || {}).links) || {};
  return Object.entries(links).map(([name, c]) =>
    `${name}: ${c.good} ok` + (c.crc_errors ? `, ${c.crc_errors} bad CRC` : "") +
    (c.counter_jumps ? `, ${c.counter_jumps} counter jumps` : "") + (c.stale_events ? `, stale ${c.stale_events}×` : "")).join("; ");
}

function alertsOf(s) {
  const out = [];
  if (s.fault !== "NONE") out.push(`fault ${s.fault}: ${faultWords(s.fault)}`);
  for (const r of s.reasons || []) out.push(r);
  for (const c of s.active_conditions || []) if (c !== s.fault) out.push(`condition ${c}`);
  if (s.fix_quality !== 4) out.push(`GNSS fix ${FIX[s.fix_quality] || s.fix_quality} (not RTK fixed)`);
  if (s.correction_age_s !== null && s.correction_age_s > 5) out.push(`corrections ${s.correction_age_s.toFixed(1)} s old`);
  if (s.telemetry && s.telemetry.enabled && !s.telemetry.healthy) out.push(`telemetry degraded: ${s.telemetry.degraded_reason}`);
  if (s.loop && s.loop.lagging) out.push("control loop lagging");
  return out.concat(linkProblems(s));
}

function alerts(list) {
  const box = $("alerts");
  const text = list.join("\n");
  if (box.dataset.text === text) return;
  box.dataset.text = text;
  box.replaceChildren(...list.map((a) => { const d = document.createElement("div"); d.className = "alert"; d.textContent = a; return d; }));
}

function showStatus(s) {
  const set = (id, text) => { $(id).textContent = text; };
  const p = s.pose, c = s.command, l = s.loop || {};
  set("s-state", s.state);
  set("s-fault", s.fault === "NONE" ? "none" : `${s.fault}: ${faultWords(s.fault)}` + (faults[s.fault] ? ` — reaction: ${faults[s.fault].reaction}; reset: ${faults[s.fault].reset}` : ""));
  set("s-reasons", (s.reasons || []).join("; ") || "–");
  set("s-fix", `${FIX[s.fix_quality] || "unknown"} (${s.fix_quality})` + (s.fix_lat_lon ? `, ${s.fix_lat_lon[0].toFixed(7)} ${s.fix_lat_lon[1].toFixed(7)}` : ""));
  set("s-corr", fmt(s.correction_age_s, 1, " s"));
  set("s-speed", p ? `${p.speed_mps.toFixed(2)} m/s` : "–");
  set("s-cmd", c ? `L ${c.left_mps.toFixed(2)} R ${c.right_mps.toFixed(2)} m/s (${c.mode})` : "–");
  set("s-xte", fmt(s.xte_m, 3, " m"));
  set("s-progress", s.progress === null ? "–" : `${(100 * s.progress).toFixed(1)} %`);
  set("s-deck", s.deck_on ? "on" : "off");
  set("s-coverage", coverageText(s.coverage) || "–");
  set("s-loop", l.rate_hz ? `${l.rate_hz} Hz, iteration p99 ${(1000 * l.iteration_p99_s).toFixed(2)} ms, max ${(1000 * l.iteration_max_s).toFixed(2)} ms, ${l.overruns} overruns` : "–");
  set("s-links", linkCounts(s) || "–");
  set("s-gnss", s.gnss ? `${s.gnss.port} ${s.gnss.connected ? "connected" : "not connected"}` : "–");
  set("s-telemetry", !s.telemetry || !s.telemetry.enabled ? "off" : s.telemetry.healthy ? "ok" : `degraded: ${s.telemetry.degraded_reason}`);
  set("s-path", s.active_path_id || "none");
}

// ---------------------------------------------------------------- the map

const SEGMENT_COLOURS = {mow: "#4aa3ff", headland: "#00e5ff", turn: "#ffeb3b", transit: "#bdbdbd", path: "#4aa3ff"};

const map = {
  canvas: null, ctx: null, field: null, path: null, pathId: undefined, preview: null,
  scale: 10, cx: 0, cy: 0, fitted: false,

  // The mown area: the deck's width swept along the mown chords, on an offscreen canvas in
  // the view's pixels.  A new chord is drawn onto it alone; the whole is drawn again only
  // when the view (pan, zoom, size) or the mown trail itself changes.
  swath: {
    canvas: document.createElement("canvas"), key: "", chords: 0,
    style(c) { c.strokeStyle = "#b5e48c"; c.lineWidth = Math.max(1, mown.deckWidth * map.scale); c.lineCap = "butt"; c.lineJoin = "round"; },
    render() {
      const key = [map.cx, map.cy, map.scale, map.canvas.width, map.canvas.height, mown.deckWidth, mown.path].join();
      if (key === this.key) return;
      this.key = key;
      Object.assign(this.canvas, {width: map.canvas.width, height: map.canvas.height});
      const c = this.canvas.getContext("2d"), pts = mown.points;
      this.style(c); this.chords = 0;
      c.beginPath();
      pts.forEach((p, i) => {
        if (p[2] && i) { c.lineTo(map.X(p[0]), map.Y(p[1])); this.chords++; } else c.moveTo(map.X(p[0]), map.Y(p[1]));
      });
      c.stroke();
    },
    chord(i) {  // point i joined to i - 1 (and i - 2 before it, for a round join)
      if (!this.key || !map.ctx) return;
      const c = this.canvas.getContext("2d"), pts = mown.points;
      const from = i >= 2 && pts[i - 1][2] ? i - 2 : i - 1;
      this.style(c); c.beginPath(); c.moveTo(map.X(pts[from][0]), map.Y(pts[from][1]));
      for (let k = from + 1; k <= i; k++) c.lineTo(map.X(pts[k][0]), map.Y(pts[k][1]));
      c.stroke(); this.chords++;
    },
    pixels() {  // how many of the view's pixels are mown (for the tests)
      const d = this.canvas.getContext("2d").getImageData(0, 0, this.canvas.width, this.canvas.height).data;
      let n = 0;
      for (let i = 3; i < d.length; i += 4) if (d[i]) n++;
      return n;
    },
  },

  init() {
    this.canvas = $("map");
    if (!this.canvas) return;
    this.ctx = this.canvas.getContext("2d");
    const resize = () => { this.canvas.width = this.canvas.clientWidth; this.canvas.height = this.canvas.clientHeight; this.draw(); };
    window.addEventListener("resize", resize);
    resize();
    let drag = null;
    this.canvas.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; });
    window.addEventListener("mouseup", () => { drag = null; });
    window.addEventListener("mousemove", (e) => {
      if (!drag) return;
      this.cx -= (e.clientX - drag[0]) / this.scale; this.cy += (e.clientY - drag[1]) / this.scale;
      drag = [e.clientX, e.clientY]; this.draw();
    });
    this.canvas.addEventListener("wheel", (e) => { e.preventDefault(); this.zoom(e.deltaY < 0 ? 1.2 : 1 / 1.2); });
    if ($("fit")) {
      $("fit").onclick = () => this.fit();
      $("zoom-in").onclick = () => this.zoom(1.5);
      $("zoom-out").onclick = () => this.zoom(1 / 1.5);
    }
    fetch("/api/field").then((r) => r.json()).then((f) => { if (f.ok) { this.field = f; this.fitted = false; this.draw(); } });
  },
  zoom(f) { this.scale = Math.min(500, Math.max(0.5, this.scale * f)); this.draw(); },
  points() {
    let pts = [];
    if (this.field) pts = pts.concat(this.field.boundary);
    if (this.path) pts = pts.concat(this.path.points);
    if (this.preview) pts = pts.concat(this.preview.points);
    if (latest && latest.status && latest.status.pose) pts.push([latest.status.pose.e_m, latest.status.pose.n_m]);
    return pts;
  },
  fit() {
    const pts = this.points();
    if (!pts.length || !this.canvas) return;
    const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
    const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
    this.cx = (x0 + x1) / 2; this.cy = (y0 + y1) / 2;
    this.scale = 0.9 * Math.min(this.canvas.width / Math.max(1, x1 - x0), this.canvas.height / Math.max(1, y1 - y0));
    this.fitted = true; this.draw();
  },
  loadActive(id) {
    this.pathId = id;
    this.path = null;
    if (!id) { this.draw(); return; }
    fetch(`/api/paths/${id}/geometry`).then((r) => r.json()).then((g) => { if (g.ok && this.pathId === id) { this.path = g; this.fitted = false; this.draw(); } });
  },
  X(e) { return this.canvas.width / 2 + (e - this.cx) * this.scale; },
  Y(n) { return this.canvas.height / 2 - (n - this.cy) * this.scale; },
  line(pts, close) {
    const c = this.ctx;
    c.beginPath();
    pts.forEach((p, i) => (i ? c.lineTo(this.X(p[0]), this.Y(p[1])) : c.moveTo(this.X(p[0]), this.Y(p[1]))));
    if (close) c.closePath();
  },
  drawPath(path) {  // a mission's segments by kind (reverse dashed, pivots ringed), else one line
    const c = this.ctx, pts = path.points, drawn = {};
    const segments = path.segments && path.segments.length ? path.segments : [{kind: "path", direction: "forward", start: 0, end: pts.length - 1}];
    c.lineWidth = 4;  // under the trail (1.5 px), which would hide a thinner line
    for (const g of segments) {
      const key = g.direction === "forward" ? g.kind : g.direction;
      drawn[key] = (drawn[key] || 0) + 1;
      if (g.direction === "pivot") {
        const p = pts[g.start];
        c.strokeStyle = "#ff4081"; c.setLineDash([]); c.lineWidth = 3; c.beginPath(); c.arc(this.X(p[0]), this.Y(p[1]), 8, 0, 2 * Math.PI); c.stroke(); c.lineWidth = 4;
        continue;
      }
      c.strokeStyle = SEGMENT_COLOURS[g.kind] || SEGMENT_COLOURS.path;
      c.setLineDash(g.direction === "reverse" ? [5, 4] : []);
      this.line(pts.slice(g.start, g.end + 1)); c.stroke();
    }
    c.setLineDash([]);
    this.canvas.dataset.segments = JSON.stringify(drawn);
  },
  draw() {
    if (!this.ctx) return;
    if (!this.fitted && this.points().length) { this.fit(); return; }
    const c = this.ctx, f = this.field;
    c.fillStyle = "#1d2a1d"; c.fillRect(0, 0, this.canvas.width, this.canvas.height);
    if (f) {
      this.line(f.boundary, true); c.fillStyle = "#35552f"; c.fill(); c.strokeStyle = "#9c6"; c.lineWidth = 2; c.stroke();
      for (const k of f.keepouts) { this.line(k, true); c.fillStyle = "#555"; c.fill(); }
      c.strokeStyle = "#2a4020";
      for (const r of f.rows) { c.lineWidth = Math.max(1, 2 * r.r * this.scale); this.line(r.points); c.stroke(); }
      c.fillStyle = "#2e7d32";
      for (const t of f.trees) { c.beginPath(); c.arc(this.X(t.x), this.Y(t.y), Math.max(2, t.r * this.scale), 0, 2 * Math.PI); c.fill(); }
    }
    this.swath.render();
    c.globalAlpha = 0.55; c.drawImage(this.swath.canvas, 0, 0); c.globalAlpha = 1;
    this.canvas.dataset.mownChords = this.swath.chords;
    if (this.path) this.drawPath(this.path); else delete this.canvas.dataset.segments;
    if (this.preview) { c.strokeStyle = "#d17bff"; c.lineWidth = 2; c.setLineDash([6, 4]); this.line(this.preview.points); c.stroke(); c.setLineDash([]); }
    if (trail.length > 1) { c.strokeStyle = "#ffa726"; c.lineWidth = 1.5; this.line(trail); c.stroke(); }
    const s = latest && latest.status;
    if (s && s.pose) {
      const p = s.pose, h = p.heading_deg * Math.PI / 180, x = this.X(p.e_m), y = this.Y(p.n_m);
      const L = Math.max(10, 0.6 * this.scale);
      c.save(); c.translate(x, y); c.rotate(-h);
      c.beginPath(); c.moveTo(L, 0); c.lineTo(-L * 0.6, L * 0.5); c.lineTo(-L * 0.6, -L * 0.5); c.closePath();
      c.fillStyle = s.fault !== "NONE" ? "#ff5252" : "#fff"; c.fill(); c.strokeStyle = "#000"; c.lineWidth = 1; c.stroke();
      c.restore();
      this.canvas.dataset.poseE = p.e_m; this.canvas.dataset.poseN = p.n_m;
    }
    c.fillStyle = "#ccc"; c.font = "12px sans-serif";
    const bar = 10 ** Math.floor(Math.log10(150 / this.scale));
    c.fillRect(10, this.canvas.height - 14, bar * this.scale, 3);
    c.fillText(`${bar} m`, 10, this.canvas.height - 20);
  },
};

// ---------------------------------------------------------------- pages

function initControl() {
  for (const b of document.querySelectorAll(".controls button")) {
    if (b.dataset.cmd === "start") continue;
    b.onclick = () => command(b.dataset.cmd);
  }
  $("cmd-start").onclick = () => {
    const s = latest && latest.status;
    $("confirm-text").textContent = s ? `State ${s.state}; path ${s.active_path_id || "none"}; fix ${FIX[s.fix_quality] || s.fix_quality}.` : "mowerd's state is not known yet.";
    const problems = s ? alertsOf(s) : ["no status from mowerd"];
    if (s && !s.active_path_id) problems.unshift("no active path: select one on the Paths page");
    $("confirm-problems").replaceChildren(...problems.map((p) => { const li = document.createElement("li"); li.textContent = p; return li; }));
    $("confirm-start").showModal();
  };
  $("confirm-start").addEventListener("close", () => { if ($("confirm-start").returnValue === "ok") command("start"); });
}

async function refreshPaths() {
  const doc = await (await fetch("/api/paths")).json();
  const body = $("paths-table").tBodies[0];
  if (!doc.ok) { body.innerHTML = ""; $("upload-result").textContent = doc.error; return; }
  body.replaceChildren(...doc.paths.map((p) => {
    const tr = document.createElement("tr");
    const cells = [p.path_id + (p.active ? " (active)" : ""), p.points, p.length_m.toFixed(1) + " m", (p.planner || {}).name || "", new Date(p.stored_at * 1000).toLocaleString()];
    for (const text of cells) { const td = document.createElement("td"); td.textContent = text; tr.appendChild(td); }
    const td = document.createElement("td");
    const show = document.createElement("button"); show.textContent = "preview";
    show.onclick = async () => { const g = await (await fetch(`/api/paths/${p.path_id}/geometry`)).json(); if (g.ok) { map.preview = g; map.fitted = false; map.draw(); } else toast(g.error, true); };
    td.appendChild(show);
    if (!p.active) {
      const sel = document.createElement("button"); sel.textContent = "select"; sel.className = "op";
      sel.onclick = async () => { const r = await post(`/api/paths/${p.path_id}/select`); toast(r.ok ? `path ${p.path_id} selected` : `select refused: ${r.error}`, !r.ok); refreshPaths(); };
      td.appendChild(sel);
    }
    tr.appendChild(td);
    return tr;
  }));
}

function initPaths() {
  const form = $("upload-form");
  const send = async (url) => {
    const data = new FormData(form);
    data.set("select", $("upload-select").checked ? "1" : "");
    const r = await post(url, data);
    const out = $("upload-result");
    out.className = r.ok ? "ok" : "error";
    if (!r.ok) { out.textContent = `refused: ${r.error}`; return r; }
    if (r.preview) { map.preview = r.preview; map.fitted = false; map.draw(); out.textContent = `valid: ${r.preview.points.length} points shown (dashed)`; }
    if (r.path) { out.textContent = `uploaded ${r.path.path_id}` + ($("upload-select").checked ? " and selected" : ""); refreshPaths(); }
    return r;
  };
  $("upload-check").onclick = () => send("/api/paths/check");
  form.onsubmit = (e) => { e.preventDefault(); send("/api/paths/upload"); };
  refreshPaths();
}

async function initRuns() {
  const doc = await (await fetch("/api/runs")).json();
  const body = $("runs-table").tBodies[0];
  body.replaceChildren(...(doc.runs || []).map((r) => {
    const tr = document.createElement("tr");
    const link = document.createElement("a"); link.href = `#run-${r.id}`; link.textContent = r.id;
    link.onclick = () => showRun(r.id);
    const cells = [link, new Date(r.wall_start * 1000).toLocaleString(), r.path_id, r.controller, r.duration_s === null ? "running" : r.duration_s.toFixed(1) + " s", r.distance_m === null ? "–" : r.distance_m.toFixed(1) + " m", r.outcome || "–"];
    for (const c of cells) { const td = document.createElement("td"); if (typeof c === "object") td.appendChild(c); else td.textContent = c; tr.appendChild(td); }
    return tr;
  }));
  if (!(doc.runs || []).length) body.innerHTML = '<tr><td colspan="7">no runs recorded yet</td></tr>';
  const m = location.hash.match(/^#run-(\d+)$/);
  if (m) showRun(Number(m[1]));
}

async function showRun(id) {
  const box = $("run-detail");
  box.textContent = `run ${id}: building the report…`;
  const doc = await (await fetch(`/api/runs/${id}`)).json();
  if (!doc.ok) { box.textContent = doc.error; return; }
  const rows = Object.entries(doc.summary).filter(([, v]) => typeof v !== "object" || v === null);
  box.innerHTML = "";
  const h = document.createElement("h2"); h.textContent = `Run ${id}`; box.appendChild(h);
  const t = document.createElement("table"); t.className = "status";
  for (const [k, v] of rows) { const tr = t.insertRow(); tr.insertCell().textContent = k; tr.insertCell().textContent = typeof v === "number" ? (Number.isInteger(v) ? v : v.toFixed(4)) : String(v); }
  box.appendChild(t);
  const dl = document.createElement("p"); dl.className = "downloads"; dl.append("downloads: ");
  for (const what of doc.exports) for (const f of ["csv", "json"]) { const a = document.createElement("a"); a.href = `/api/runs/${id}/export/${what}.${f}`; a.textContent = `${what}.${f}`; dl.append(a, " "); }
  box.appendChild(dl);
  for (const name of doc.pngs) { const img = document.createElement("img"); img.src = `/api/runs/${id}/${name}.png`; img.alt = name; box.appendChild(img); }
}

// ---------------------------------------------------------------- start

if (page !== "login") {
  $("stop").onclick = () => command("stop");
  $("logout").onclick = async () => { await post("/logout"); location.href = "/login"; };
  if (role !== "operator") for (const el of document.querySelectorAll(".op")) el.disabled = true;
  fetch("/api/faults").then((r) => r.json()).then((f) => { faults = f; });
  map.init();
  if (page === "control") initControl();
  if (page === "paths") initPaths();
  if (page === "runs") initRuns();
  connect();
}
