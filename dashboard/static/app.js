// Phalanx dashboard page: history from /api/series once, then frames from /api/stream (SSE).
// Rendering is coalesced to one pass per animation frame; charts use Plotly.extendTraces with a
// bounded window so many agents stay smooth. window.phxStats exposes counters for the tests and
// the benchmark (frames received, renders, per-frame receive times and agent ticks).
"use strict";

const WINDOW_S = 60;          // seconds of history on the time charts
const MAX_POINTS = 700;       // per trace kept in the browser (60 s at 10 samples/s)
const TRAIL_FRAMES = 40;      // formation trails: last positions, one per frame
const $ = (id) => document.getElementById(id);

const stats = { frames: 0, renders: 0, log: [], renderTimes: [], eDraws: [], errors: 0 };
window.phxStats = stats;

let cfg = null;
let cursor = null;            // run time of the last sample received
let latest = null;            // the latest frame
let dirty = false;
let trails = [];              // per agent: [[x, y], ...]
let selected = null;          // agent whose attack chart is shown
let attHistory = null;        // {t: [], ya: [[...]], yah: [[...]]} for the selected agent
const pendingSeries = [];     // series chunks not yet drawn

// ---- token: from #token=..., kept in sessionStorage ---------------------------------------
(function initToken() {
  const m = location.hash.match(/token=([^&]+)/);
  if (m) { sessionStorage.setItem("phx-token", decodeURIComponent(m[1])); history.replaceState(null, "", location.pathname); }
  $("token").value = sessionStorage.getItem("phx-token") || "";
  $("token").addEventListener("change", () => sessionStorage.setItem("phx-token", $("token").value.trim()));
})();

async function api(method, path, body) {
  const headers = { "Content-Type": "application/json" };
  const tok = ($("token").value || "").trim();
  if (tok) headers["Authorization"] = "Bearer " + tok;
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  let data = null;
  try { data = await r.json(); } catch (e) { data = null; }
  if (!r.ok) throw new Error((data && data.detail) ? `${r.status}: ${data.detail}` : `HTTP ${r.status}`);
  return data;
}

function say(el, text, ok) { el.textContent = text; el.className = "msg " + (ok ? "ok" : "err"); }
const fmt = (v, d = 3) => (v === null || v === undefined || !isFinite(v)) ? "–" : Number(v).toPrecision(d);
const vec = (v) => v ? "[" + v.map((x) => fmt(x)).join(", ") + "]" : "–";
const pos = (v) => (v === null || v === undefined) ? null : Math.max(v, 1e-9); // log axes

// ---- charts: data live in bounded JS buffers; one Plotly.react per chart per render ----------
const layoutBase = (ytitle, logy) => ({
  margin: { l: 50, r: 10, t: 6, b: 30 }, xaxis: { title: { text: "t (s)" } },
  yaxis: { title: { text: ytitle }, type: logy ? "log" : "linear", exponentformat: "power" },
  showlegend: true, legend: { orientation: "h", y: 1.12, font: { size: 10 } }, uirevision: "keep",
});
const plotCfg = { displayModeBar: false, responsive: true, staticPlot: false };
const buf = { t: [], E: [], est: [], err: [], zerr: [] };      // time charts
const abuf = { t: [], ya: [], yah: [] };                      // the selected agent's attack
const layouts = {};
let revision = 0;

function initCharts() {
  const ids = cfg.followers, p = cfg.p;
  buf.err = ids.map(() => []); buf.zerr = ids.map(() => []);
  abuf.ya = Array.from({ length: p }, () => []); abuf.yah = Array.from({ length: p }, () => []);
  layouts["chart-E"] = layoutBase("log scale", true);
  layouts["chart-err"] = layoutBase("‖e_i‖", true);
  layouts["chart-zerr"] = layoutBase("‖ζ_i − x‖", true);
  layouts["chart-att"] = layoutBase("attack", false);
  layouts["chart-form"] = {
    margin: { l: 40, r: 10, t: 6, b: 30 }, xaxis: { title: { text: "y₁" } },
    yaxis: { title: { text: "y₂" }, scaleanchor: "x" }, showlegend: true,
    legend: { orientation: "h", y: 1.1, font: { size: 10 } }, uirevision: "keep",
  };
  for (const id of Object.keys(layouts)) Plotly.newPlot(id, [], layouts[id], plotCfg);
  const sel = $("att-agent");
  sel.innerHTML = ids.map((a) => `<option value="${a}">${a}</option>`).join("");
  selected = ids.includes(2) ? 2 : ids[0];
  sel.value = String(selected);
  sel.addEventListener("change", () => { selected = Number(sel.value); loadAttackHistory(); });
  $("net-topo").innerHTML = Object.keys(cfg.topologies).map((n) => `<option>${n}</option>`).join("");
  trails = ids.map(() => []);
}

function trim(b, keys) { // drop samples older than the window, and beyond MAX_POINTS
  const tmax = b.t[b.t.length - 1];
  let n = 0;
  while (n < b.t.length && (b.t[n] < tmax - WINDOW_S || b.t.length - n > MAX_POINTS)) n++;
  if (!n) return;
  b.t.splice(0, n);
  for (const k of keys) { const v = b[k]; if (Array.isArray(v[0])) v.forEach((a) => a.splice(0, n)); else v.splice(0, n); }
}

async function loadAttackHistory() {
  abuf.t = []; abuf.ya = abuf.ya.map(() => []); abuf.yah = abuf.yah.map(() => []);
  const since = cursor === null ? "" : `&since=${cursor - WINDOW_S}`;
  const s = await api("GET", `/api/series?agents=${selected}&attack=true&max_points=600&min_dt=0.1${since}`);
  const a = s.attack && s.attack[String(selected)];
  if (a) appendAttack(s.t, a);
  markDirty(["att"]);
  if (!dirty && latest) { dirty = true; requestAnimationFrame(render); }
}

function appendAttack(t, a) {
  const p = cfg.p;
  for (let j = 0; j < t.length; j++) {
    abuf.t.push(t[j]);
    for (let c = 0; c < p; c++) { abuf.ya[c].push(a.true[j] ? a.true[j][c] : null); abuf.yah[c].push(a.estimated[j] ? a.estimated[j][c] : null); }
  }
  trim(abuf, ["ya", "yah"]);
}

function appendSeries(s) {
  if (!s.t.length) return;
  const ids = cfg.followers;
  for (let j = 0; j < s.t.length; j++) {
    buf.t.push(s.t[j]); buf.E.push(pos(s.E[j])); buf.est.push(pos(s.estimator_error[j]));
    ids.forEach((a, k) => { buf.err[k].push(pos((s.errors[a] || [])[j])); buf.zerr[k].push(pos((s.zeta_errors[a] || [])[j])); });
  }
  trim(buf, ["E", "est", "err", "zerr"]);
  const a = s.attack && s.attack[String(selected)];
  if (a) appendAttack(s.t, a);
  markDirty(["E", "err", "zerr", "att"]);
}

function chartLayout(id) {
  const tmax = buf.t.length ? buf.t[buf.t.length - 1] : 0;
  const range = [Math.max(0, tmax - WINDOW_S), tmax + 0.5];
  return Object.assign(layouts[id], { datarevision: ++revision, xaxis: Object.assign(layouts[id].xaxis, { range }) });
}
function drawE() {
  Plotly.react("chart-E", [
    { x: buf.t, y: buf.E, name: "E(t)", mode: "lines", line: { width: 2 } },
    { x: buf.t, y: buf.est, name: "max ‖ζ_i − x‖", mode: "lines", line: { width: 1, dash: "dot" } },
  ], chartLayout("chart-E"), plotCfg);
  stats.eDraws.push(performance.timeOrigin + performance.now());
  if (stats.eDraws.length > 2000) stats.eDraws.splice(0, 1000);
}
function drawAgents(id, rows) {
  const ids = cfg.followers;
  if (ids.length <= 12) {
    Plotly.react(id, ids.map((a, k) => ({ x: buf.t, y: rows[k], name: `agent ${a}`, mode: "lines", line: { width: 1 } })),
      chartLayout(id), plotCfg);
    return;
  }
  // many agents: one grey trace for all (null-separated: one SVG path, not N) + the selected one
  const x = [], y = [];
  rows.forEach((r) => { for (let j = 0; j < r.length; j++) { x.push(buf.t[j]); y.push(r[j]); } x.push(null); y.push(null); });
  const k = ids.indexOf(selected);
  Plotly.react(id, [
    { x, y, name: `all ${ids.length} agents`, mode: "lines", line: { width: 1, color: "rgba(90,100,115,0.45)" }, hoverinfo: "skip" },
    { x: buf.t, y: k >= 0 ? rows[k] : [], name: `agent ${selected}`, mode: "lines", line: { width: 2, color: "#d73027" } },
  ], chartLayout(id), plotCfg);
}
function drawAttack() {
  const tr = [];
  abuf.ya.forEach((v, c) => tr.push({ x: abuf.t, y: v, name: `y^a[${c + 1}] (true)`, mode: "lines", line: { width: 2 } }));
  abuf.yah.forEach((v, c) => tr.push({ x: abuf.t, y: v, name: `ŷ^a[${c + 1}] (estimate)`, mode: "lines", line: { width: 2, dash: "dash" } }));
  Plotly.react("chart-att", tr, chartLayout("chart-att"), plotCfg);
}

// Panels are redrawn one per animation frame, the most overdue first (target periods in ms):
// a Plotly redraw costs 10-90 ms on a loaded 2-core machine, so drawing everything in one pass
// would drop the page below 5 Hz; this way E(t) keeps ~10 Hz and the rest follow.
const PANELS = {
  E: { every: 100, draw: drawE },
  form: { every: 150, draw: () => drawFormation(latest.agents) },
  dom: { every: 150, draw: () => { drawTopology(latest.topology || {}); drawTables(latest); } },
  err: { every: 300, draw: () => drawAgents("chart-err", buf.err) },
  zerr: { every: 400, draw: () => drawAgents("chart-zerr", buf.zerr) },
  att: { every: 250, draw: drawAttack },
};
for (const p of Object.values(PANELS)) { p.dirty = false; p.last = 0; }
function markDirty(names) { for (const n of names) PANELS[n].dirty = true; }

function formationTraces() {
  return [
    { x: [], y: [], name: "trails", mode: "lines", line: { width: 1, color: "#9aa5b1" }, hoverinfo: "skip" },
    { x: [], y: [], name: "desired", mode: "markers", marker: { symbol: "circle-open", size: 11, color: "#1a9850" } },
    { x: [], y: [], name: "agents", mode: "markers+text", text: [], textposition: "top center", marker: { size: 8, color: "#2166ac" } },
    { x: [], y: [], name: "leaders", mode: "markers", marker: { symbol: "star", size: 13, color: "#d73027" } },
    { x: [], y: [], name: "leaders' hull", mode: "lines", line: { width: 1, color: "#d73027", dash: "dot" }, hoverinfo: "skip" },
  ];
}

function hull(pts) { // Andrew's monotone chain; closed polygon
  const P = pts.filter((q) => q[0] !== null && q[1] !== null).slice().sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  if (P.length < 3) return P;
  const cross = (o, a, b) => (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  const lo = [], up = [];
  for (const q of P) { while (lo.length >= 2 && cross(lo[lo.length - 2], lo[lo.length - 1], q) <= 0) lo.pop(); lo.push(q); }
  for (const q of P.slice().reverse()) { while (up.length >= 2 && cross(up[up.length - 2], up[up.length - 1], q) <= 0) up.pop(); up.push(q); }
  const h = lo.slice(0, -1).concat(up.slice(0, -1));
  h.push(h[0]);
  return h;
}

// ---- applying data ------------------------------------------------------------------------
function pushTrails(ag) {
  const c1 = cfg.p > 1 ? 1 : 0;
  ag.y.forEach((y, k) => {
    if (y && y[0] !== null) { trails[k].push([y[0], cfg.p > 1 ? y[c1] : 0]); if (trails[k].length > TRAIL_FRAMES) trails[k].shift(); }
  });
}

function drawFormation(ag) {
  const c0 = 0, c1 = cfg.p > 1 ? 1 : 0;
  const tx = [], ty = [];
  trails.forEach((tr) => { for (const q of tr) { tx.push(q[0]); ty.push(q[1]); } tx.push(null); ty.push(null); });
  const g = (rows, c) => rows.map((v) => (v ? v[c] : null));
  const ly = ag.leader_y.map((v) => [v ? v[c0] : null, v ? (cfg.p > 1 ? v[c1] : 0) : null]);
  const h = hull(ly);
  Plotly.react("chart-form", [
    Object.assign(formationTraces()[0], { x: tx, y: ty }),
    Object.assign(formationTraces()[1], { x: g(ag.desired, c0), y: g(ag.desired, c1) }),
    Object.assign(formationTraces()[2], { x: g(ag.y, c0), y: g(ag.y, c1), text: ag.ids.map(String) }),
    Object.assign(formationTraces()[3], { x: ly.map((q) => q[0]), y: ly.map((q) => q[1]) }),
    Object.assign(formationTraces()[4], { x: h.map((q) => q[0]), y: h.map((q) => q[1]) }),
  ], layouts["chart-form"], plotCfg);
}

function nodePos() {
  const ids = cfg.followers, L = cfg.leaders, P = {};
  ids.forEach((a, k) => { const th = 2 * Math.PI * k / ids.length - Math.PI / 2; P[a] = [Math.cos(th), Math.sin(th)]; });
  L.forEach((a, k) => { const th = 2 * Math.PI * k / Math.max(L.length, 1); P[a] = L.length === 1 ? [0, 0] : [0.3 * Math.cos(th), 0.3 * Math.sin(th)]; });
  return P;
}

function drawTopology(tp) {
  const P = nodePos(), svg = $("topo");
  const active = new Set((tp.edges || []).map((e) => `${e[0]}->${e[1]}`));
  const all = new Map();
  for (const edges of Object.values(cfg.topologies)) for (const e of edges) all.set(`${e[0]}->${e[1]}`, e);
  for (const e of tp.edges || []) all.set(`${e[0]}->${e[1]}`, e);
  let s = '<defs><marker id="ar" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="5" markerHeight="5" orient="auto"><path d="M0,0L10,5L0,10z" fill="#555"/></marker></defs>';
  for (const [k, e] of all) {
    const a = P[e[0]], b = P[e[1]]; if (!a || !b) continue;
    const dx = b[0] - a[0], dy = b[1] - a[1], d = Math.hypot(dx, dy) || 1, r = 0.09;
    const x1 = a[0] + dx / d * r, y1 = a[1] + dy / d * r, x2 = b[0] - dx / d * r, y2 = b[1] - dy / d * r;
    const on = active.has(k), dropped = (tp.dropped || {})[k] || 0;
    const loss = (tp.loss || {})[k];
    const style = on ? `stroke="#555" stroke-width="0.02"` : `stroke="#d73027" stroke-width="0.012" stroke-dasharray="0.04 0.03"`;
    s += `<line x1="${x1}" y1="${y1}" x2="${x2}" y2="${y2}" ${style} marker-end="url(#ar)"><title>${k} delivered ${(tp.delivered || {})[k] || 0}, dropped ${dropped}${loss ? ", loss " + loss : ""}</title></line>`;
  }
  for (const [a, q] of Object.entries(P)) {
    const leader = cfg.leaders.includes(Number(a));
    s += `<circle cx="${q[0]}" cy="${q[1]}" r="0.085" fill="${leader ? "#d73027" : "#2166ac"}"/><text x="${q[0]}" y="${q[1] + 0.03}" font-size="0.09" text-anchor="middle" fill="#fff">${a}</text>`;
  }
  svg.innerHTML = s;
  const keys = Array.from(new Set([...Object.keys(tp.delivered || {}), ...Object.keys(tp.dropped || {})])).sort();
  $("edges").querySelector("tbody").innerHTML = keys.map((k) =>
    `<tr><td>${k}</td><td>${(tp.delivered || {})[k] || 0}</td><td>${(tp.dropped || {})[k] || 0}</td><td>${(tp.loss || {})[k] ?? ""}</td></tr>`).join("");
}

function describeSignal(sg) {
  if (!sg) return "";
  return Object.entries(sg).filter(([, v]) => v !== null && v !== undefined)
    .map(([k, v]) => k === "kind" ? v : `${k}=${JSON.stringify(v)}`).join(" ");
}

function detectorCell(ag, k) {
  // the residual detector (a scenario with one): alarms so far, red while it alarms
  if (!ag.detector) return "<td>–</td>";
  const on = ag.alarm && ag.alarm[k];
  const stat = ag.statistic ? ag.statistic[k] : null;
  return `<td${on ? ' class="alarm" style="color:#d73027;font-weight:bold"' : ""} title="${ag.detector}: statistic ${fmt(stat)} / threshold ${fmt(ag.threshold)}">${ag.alarms ? ag.alarms[k] : 0}${on ? " ⚠" : ""}</td>`;
}

function drawTables(f) {
  const ag = f.agents;
  $("det-head").textContent = ag.detector ? `alarms (${ag.detector})` : "alarms";
  $("att-table").querySelector("tbody").innerHTML = ag.ids.map((a, k) => {
    const ya = ag.ya[k], yh = ag.ya_hat[k];
    const d = ya && yh ? Math.hypot(...ya.map((v, c) => (v ?? 0) - (yh[c] ?? 0))) : null;
    return `<tr${ag.attacked[k] ? ' style="font-weight:bold"' : ""}><td>${a}</td><td>${vec(ya)}</td><td>${vec(yh)}</td><td>${fmt(d)}</td>${detectorCell(ag, k)}</tr>`;
  }).join("");
  $("attacks").querySelector("tbody").innerHTML = (f.attacks || []).map((x) => {
    const id = String(x.id ?? "");
    const until = x.stop_s ?? x.until_s ?? (x.duration_s ? `+${x.duration_s}` : "∞");
    const ended = x.active === false ? ' class="ended" title="not in force (ended or not started)"' : "";
    return `<tr${ended}><td>${id}</td><td>${(x.agents || [x.agent]).join(", ")}</td><td>${describeSignal(x.signal)}</td><td>${fmt(x.start_s, 4)}</td><td>${typeof until === "number" ? fmt(until, 4) : until}</td>` +
      `<td><button data-stop="${encodeURIComponent(id)}">stop</button></td></tr>`;
  }).join("");
  $("procs").innerHTML = Object.entries(f.processes || {}).sort().map(([n, ok]) => `<li class="${ok ? "alive" : ""}">${n}</li>`).join("");
  $("counters").textContent = Object.entries(f.counters || {}).map(([k, v]) => `${k} ${v}`).join(", ");
  // who is connected (liveliness tokens; under --secure only an identity's certificate holder has its token)
  const denied = Object.entries(f.denials || {}).filter(([, d]) => d.acl_denied || d.tls_refused)
    .map(([n, d]) => `${n} ${d.acl_denied || 0}` + (d.tls_refused ? ` (+${d.tls_refused} TLS)` : "")).join(", ");
  $("link").textContent = (f.secure ? "Zenoh: mutual TLS + access control. " : "Zenoh: plain (no --secure). ") +
    `Connected: ${(f.connected || []).join(", ") || "–"}.` + (denied ? ` Denied: ${denied}.` : "");
  $("history").innerHTML = (f.history || []).slice().reverse().map((h) => `<li>t=${fmt(h.t, 4)} ${h.topology} (${h.mode})</li>`).join("");
}

function drawHeader(f) {
  $("time").textContent = fmt(f.t, 5);
  $("tick").textContent = f.tick >= 0 ? f.tick : "–";
  $("mode").textContent = f.mode || "?";
  const tp = f.topology || {};
  $("topology").textContent = tp.name || "–";
  $("topomode").textContent = tp.mode && tp.mode !== "schedule" ? `(${tp.mode})` : "";
  const E = f.series.E.filter((v) => v !== null);
  if (E.length) $("E").textContent = fmt(E[E.length - 1]);
}

function render() {
  dirty = false;
  if (!latest) return;
  const now = performance.now();
  while (pendingSeries.length) appendSeries(pendingSeries.shift());
  drawHeader(latest);
  let best = null, score = -1;
  if (PANELS.E.dirty && now - PANELS.E.last >= PANELS.E.every) { best = "E"; score = Infinity; } // E(t) first
  for (const [name, p] of Object.entries(PANELS)) {
    if (best === "E") break;
    if (!p.dirty) continue;
    const sc = (now - p.last) / p.every;
    if (sc > score) { best = name; score = sc; }
  }
  if (best !== null) {
    const p = PANELS[best];
    p.dirty = false; p.last = now;
    p.draw();
    stats.renders++;
    stats.renderTimes.push(performance.timeOrigin + performance.now());
    if (stats.renderTimes.length > 2000) stats.renderTimes.splice(0, 1000);
    stats.lastRenderMs = performance.now() - now;
  }
  if (Object.values(PANELS).some((q) => q.dirty)) { dirty = true; requestAnimationFrame(render); }
}

function onFrame(f) {
  const now = performance.timeOrigin + performance.now();
  stats.frames++;
  stats.log.push([now, f.tick, f.agents.tick.slice(0, 1)[0], f.server_ns / 1e6]);
  if (stats.log.length > 20000) stats.log.splice(0, 10000);
  if (f.restart) { // time went back (a replay seeked back, the run restarted): clear the charts
    buf.t = []; buf.E = []; buf.est = []; buf.err = buf.err.map(() => []); buf.zerr = buf.zerr.map(() => []);
    abuf.t = []; abuf.ya = abuf.ya.map(() => []); abuf.yah = abuf.yah.map(() => []);
    trails = trails.map(() => []); pendingSeries.length = 0; cursor = null;
  }
  latest = f;
  pushTrails(f.agents);
  markDirty(["form", "dom"]);
  if (f.series.t.length) { pendingSeries.push(f.series); const t = f.series.t[f.series.t.length - 1]; if (t !== null) cursor = t; }
  $("method").textContent = latest.method || $("method").textContent;
  if (!dirty) { dirty = true; requestAnimationFrame(render); }
}

function connect() {
  const url = "/api/stream" + (cursor === null ? "" : `?since=${cursor}`);
  const es = new EventSource(url);
  es.onopen = () => { $("conn").textContent = "live"; $("conn").className = "chip ok"; };
  es.onerror = () => { $("conn").textContent = "reconnecting"; $("conn").className = "chip bad"; stats.errors++; es.close(); setTimeout(connect, 1000); };
  es.onmessage = (ev) => { try { onFrame(JSON.parse(ev.data)); } catch (e) { console.error(e); } };
}

setInterval(() => { // the page's update rate, shown in the header
  const now = performance.timeOrigin + performance.now();
  $("fps").textContent = stats.eDraws.filter((t) => t > now - 2000).length / 2;
}, 1000);

// ---- controls -----------------------------------------------------------------------------
// the form's kinds and inputs come from the installed attack components' parameter models
// (/api/config: kinds, attack_fields[kind] = [[name, type, initial text], ...])
let PARAMS = {};

function paramFields() {
  const kind = $("att-form").kind.value;
  $("att-params").innerHTML = (PARAMS[kind] || []).map(([n, t, v]) =>
    `<label>${n} <input data-param="${n}" data-type="${t}" value="${v}" size="12" title="${t === "vectors" ? "vectors separated by |" : t}"></label>`).join("");
}

function parseVector(s) { return s.split(/[\s,]+/).filter((x) => x !== "").map(Number); }

function attackBody() {
  const f = $("att-form");
  const signal = { kind: f.kind.value };
  for (const inp of $("att-params").querySelectorAll("input")) {
    const v = inp.value.trim(); if (v === "") continue;
    const t = inp.dataset.type, n = inp.dataset.param;
    signal[n] = t === "vector" ? parseVector(v) : t === "vectors" ? v.split("|").map(parseVector)
      : t === "boolean" ? v.toLowerCase() === "true" : t === "text" ? v : Number(v);
  }
  const num = (s) => (s.trim() === "" ? null : Number(s));
  return { agents: parseVector(f.agents.value), signal, start_s: num(f.start_s.value), duration_s: num(f.duration_s.value) };
}

function initControls() {
  PARAMS = cfg.attack_fields || {};
  $("att-form").kind.innerHTML = (cfg.kinds || []).map((k) => `<option value="${k}">${k.replace(/_/g, " ")}</option>`).join("");
  $("att-form").kind.addEventListener("change", paramFields);
  paramFields();
  $("att-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    try { const r = await api("POST", "/api/attacks", attackBody()); say($("att-msg"), `started attack ${r.id} on ${r.agents.join(", ")}`, true); refreshAttacks(); }
    catch (e) { say($("att-msg"), e.message, false); }
  });
  $("attacks").addEventListener("click", async (ev) => {
    const id = ev.target.dataset && ev.target.dataset.stop; if (id === undefined) return;
    try { await api("DELETE", `/api/attacks/${id}`); say($("att-msg"), `stopped ${decodeURIComponent(id)}`, true); refreshAttacks(); }
    catch (e) { say($("att-msg"), e.message, false); }
  });
  $("att-clear").addEventListener("click", async () => {
    try { await api("DELETE", "/api/attacks"); say($("att-msg"), "stopped all attacks", true); refreshAttacks(); }
    catch (e) { say($("att-msg"), e.message, false); }
  });
  const net = async (body, what) => {
    try { await api("POST", "/api/network", body); say($("net-msg"), what, true); } catch (e) { say($("net-msg"), e.message, false); }
  };
  $("net-force").addEventListener("click", () => net({ topology: $("net-topo").value }, `forced ${$("net-topo").value}`));
  $("net-resume").addEventListener("click", () => net({ schedule: "resume" }, "schedule resumed"));
  $("net-partition").addEventListener("click", () => net({ partition: $("net-part").value.split("|").map(parseVector) }, "partitioned"));
  $("net-loss").addEventListener("click", () => net({ loss: { edges: "all", p: Number($("net-p").value) } }, "loss set"));
  $("net-heal").addEventListener("click", () => net({ heal: true }, "healed"));
}

async function refreshAttacks() {
  try { const r = await api("GET", "/api/attacks"); if (latest) { latest.attacks = r.attacks; drawTables(latest); } } catch (e) { /* shown by the next frame */ }
}

async function main() {
  cfg = await api("GET", "/api/config");
  $("scenario").textContent = cfg.scenario; $("run").textContent = cfg.run;
  initCharts();
  initControls();
  const s = await api("GET", "/api/series?max_points=700&min_dt=0.1");
  if (s.t.length) {
    const last = s.t[s.t.length - 1];
    pendingSeries.push(Object.assign(s, { attack: null }));
    cursor = last;
    loadAttackHistory();
  }
  connect();
}

main().catch((e) => { $("conn").textContent = "error: " + e.message; });
