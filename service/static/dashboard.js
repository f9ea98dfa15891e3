// The operator's page of apg rsu: the intersection and its vehicles, the plan as a
// timeline of conflict-zone occupancy, the advisories, the game's internals and the
// RSU's health, live from its own API (/v1/intersection, /v1/vehicles, /v1/health and
// the plans on WS /v1/ws), or a recording replayed. Nothing is loaded from elsewhere.
import uPlot from "./vendor/uplot/uPlot.esm.js";

const SVG = "http://www.w3.org/2000/svg";
const HISTORY_S = 120; // the charts' window [s]
const VEHICLE_POLL_MS = 100; // the vehicles, at the RSU's tick rate
const HEALTH_POLL_MS = 1000;

// -- access: a read token, from ?token= (kept for the tab's session) -------------------
const params = new URLSearchParams(location.search);
if (params.get("token")) sessionStorage.setItem("apg-token", params.get("token"));
const token = sessionStorage.getItem("apg-token") || "";
const headers = token ? { Authorization: `Bearer ${token}` } : {};
const base = new URL("./", location.href); // the RSU's root (the page is served at /)

async function getJSON(path) {
  const reply = await fetch(new URL(path, base), { headers, cache: "no-store" });
  if (!reply.ok) throw new Error(`${path}: HTTP ${reply.status}`);
  return reply.json();
}

const $ = (id) => document.getElementById(id);
const el = (tag, attrs = {}, parent = null) => {
  const node = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
};
const fmt = (x, digits = 2) => (x === null || x === undefined || Number.isNaN(x) ? "–" : Number(x).toFixed(digits));

// -- the map: positions along each route's polyline ------------------------------------
let map = null; // /v1/intersection
let routeSteps = []; // per route: cumulative arc length of its polyline's points

function pointAt(pathIndex, s) {
  const route = map.routes[pathIndex];
  const pts = route.polyline, cum = routeSteps[pathIndex];
  const clamped = Math.min(Math.max(s, 0), cum[cum.length - 1]);
  let k = 1;
  while (k < cum.length - 1 && cum[k] < clamped) k++;
  const f = (clamped - cum[k - 1]) / Math.max(cum[k] - cum[k - 1], 1e-9);
  const [x0, y0] = pts[k - 1], [x1, y1] = pts[k];
  return { x: x0 + f * (x1 - x0), y: y0 + f * (y1 - y0), heading: Math.atan2(y1 - y0, x1 - x0) };
}

function drawMap() {
  const svg = $("scene");
  svg.replaceChildren();
  // the box and the approaches up to twice the stop line's distance: where the game is
  const r = Math.min(map.cooperation_radius_m, Math.max(2 * map.stop_line_m, 3 * map.box_half_m)) + 4;
  svg.setAttribute("viewBox", `${-r} ${-r} ${2 * r} ${2 * r}`);
  const world = el("g", { id: "world", transform: "scale(1,-1)" }, svg); // y north
  const h = map.box_half_m;
  el("rect", { class: "box", x: -h, y: -h, width: 2 * h, height: 2 * h }, world);
  routeSteps = map.routes.map((route) => {
    const cum = [0];
    for (let k = 1; k < route.polyline.length; k++) {
      const [a, b] = [route.polyline[k - 1], route.polyline[k]];
      cum.push(cum[k - 1] + Math.hypot(b[0] - a[0], b[1] - a[1]));
    }
    return cum;
  });
  for (const route of map.routes) {
    el("polyline", { class: "lane", points: route.polyline.map((p) => p.join(",")).join(" ") }, world);
    if (route.stop_line_s !== null) {
      const p = pointAt(route.index, route.stop_line_s);
      const [nx, ny] = [-Math.sin(p.heading), Math.cos(p.heading)];
      el("line", { class: "stop", x1: p.x - 1.6 * nx, y1: p.y - 1.6 * ny, x2: p.x + 1.6 * nx, y2: p.y + 1.6 * ny }, world);
    }
  }
  const zones = el("g", { id: "zones" }, world);
  map.zones.forEach((z, k) => {
    if (z.a_cp === null) return;
    const p = pointAt(z.a, z.a_cp);
    const g = el("g", { class: "zone", "data-zone": k }, zones);
    el("circle", { cx: p.x, cy: p.y, r: 1.4 }, g);
  });
  el("g", { id: "vehicles" }, world);
}

// -- what the page shows: one frame (vehicles, the latest plan) at a time ---------------
let vehicles = []; // VehicleView-like: vehicle_id, kind, path_index, s_m, v_mps (state optional)
let plan = null; // the latest Plan
let planAt = 0; // when it arrived (page clock, s)
let live = true;
const stateTimes = new Map(); // vehicle id -> Map(seq -> the state's t), the last 64 seen

function noteStates() {
  for (const v of vehicles) {
    if (!v.state) continue;
    let seen = stateTimes.get(v.vehicle_id);
    if (!seen) stateTimes.set(v.vehicle_id, (seen = new Map()));
    seen.set(v.state.seq, v.state.t);
    if (seen.size > 64) seen.delete(seen.keys().next().value);
  }
}

function stateAgeMs(a) {
  // the plan's time less the time of the state it was made from, when that state was seen
  const t = stateTimes.get(a.vehicle_id)?.get(a.state_seq);
  return t === undefined ? null : 1000 * (a.t - t);
}

function advisoryOf(plan) {
  const out = new Map();
  for (const a of plan?.advisories ?? []) out.set(a.vehicle_id, a);
  return out;
}

function drawVehicles() {
  if (!map) return;
  const layer = $("vehicles");
  const advice = advisoryOf(plan);
  const seen = new Set();
  for (const v of vehicles) {
    if (v.exited) continue;
    seen.add(v.vehicle_id);
    let g = layer.querySelector(`[data-vehicle="${CSS.escape(v.vehicle_id)}"]`);
    if (!g) {
      g = el("g", { "data-vehicle": v.vehicle_id }, layer);
      const body = el("g", { class: "body" }, g); // turned to the heading
      el("rect", { x: -2.25, y: -0.9, width: 4.5, height: 1.8, rx: 0.4 }, body);
      el("text", { x: 0, y: -2.2, transform: "scale(1,-1)", "text-anchor": "middle" }, g); // upright
    }
    const adv = advice.get(v.vehicle_id);
    const mode = adv ? adv.mode : "none";
    const p = pointAt(v.path_index, v.s_m);
    g.setAttribute("class", `vehicle kind-${v.kind} mode-${mode}`);
    g.setAttribute("data-kind", v.kind);
    g.setAttribute("data-mode", mode);
    g.setAttribute("data-s", v.s_m.toFixed(2));
    g.setAttribute("transform", `translate(${p.x.toFixed(2)},${p.y.toFixed(2)})`);
    g.querySelector(".body").setAttribute("transform", `rotate(${(p.heading * 180 / Math.PI).toFixed(1)})`);
    g.querySelector("text").textContent = `${v.vehicle_id} ${(3.6 * v.v_mps).toFixed(0)} km/h`;
  }
  for (const g of [...layer.children]) if (!seen.has(g.dataset.vehicle)) g.remove();
}

function zoneSpans(pathIndex) {
  // the conflict zones on a route: [zone index, entry s, exit s] along that route
  const spans = [];
  map.zones.forEach((z, k) => {
    if (z.a === pathIndex && z.a_in !== null) spans.push([k, z.a_in, z.a_out]);
    else if (z.b === pathIndex && z.b_in !== null) spans.push([k, z.b_in, z.b_out]);
  });
  return spans;
}

function drawGantt() {
  const svg = $("gantt");
  svg.replaceChildren();
  if (!map || !plan) return;
  const byId = new Map(vehicles.map((v) => [v.vehicle_id, v]));
  const rows = [];
  let horizon = 1;
  for (const a of plan.advisories) {
    const v = byId.get(a.vehicle_id);
    if (!v || a.planned_s.length < 2) continue;
    const bars = [];
    for (const [zone, sIn, sOut] of zoneSpans(v.path_index)) {
      if (a.planned_s[0] >= sOut) continue; // already through it
      const enter = a.planned_s.findIndex((s) => s >= sIn);
      if (enter < 0) continue; // not within the horizon
      const leave = a.planned_s.findIndex((s) => s >= sOut);
      const end = leave < 0 ? a.planned_s.length - 1 : leave;
      bars.push({ zone, t0: enter * a.dt, t1: end * a.dt, open: leave < 0 });
    }
    horizon = Math.max(horizon, (a.planned_s.length - 1) * a.dt);
    rows.push({ id: a.vehicle_id, mode: a.mode, bars });
  }
  const width = Math.max(svg.clientWidth, 300), rowH = 18, left = 56, top = 16;
  const height = top + rowH * Math.max(rows.length, 1) + 6;
  svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
  svg.style.height = `${height}px`;
  const x = (t) => left + (t / horizon) * (width - left - 10);
  for (let t = 0; t <= horizon + 1e-9; t += horizon > 8 ? 2 : 1) {
    el("line", { x1: x(t), y1: top - 4, x2: x(t), y2: height, stroke: "#e3e6ea" }, svg);
    el("text", { x: x(t), y: 11, "font-size": 11, "text-anchor": "middle" }, svg).textContent = `${t} s`;
  }
  rows.forEach((row, k) => {
    const y = top + k * rowH;
    const g = el("g", { "data-vehicle": row.id, "data-mode": row.mode }, svg);
    el("text", { x: 4, y: y + 13, "font-size": 12 }, g).textContent = row.id;
    for (const b of row.bars) {
      const hue = (b.zone * 67) % 360;
      const bar = el("rect", {
        x: x(b.t0), y: y + 2, width: Math.max(x(b.t1) - x(b.t0), 1.5), height: rowH - 4,
        fill: `hsl(${hue} 60% ${row.mode === "fallback" ? 80 : 55}%)`, "data-zone": b.zone,
        "data-enter-s": b.t0.toFixed(2), "data-exit-s": b.t1.toFixed(2),
      }, g);
      el("title", {}, bar).textContent = `zone ${b.zone}: ${b.t0.toFixed(1)}–${b.t1.toFixed(1)} s${b.open ? "+" : ""}`;
    }
  });
  // the zones some plan reserves are highlighted on the map
  const reserved = new Set(rows.flatMap((r) => r.bars.map((b) => b.zone)));
  for (const z of document.querySelectorAll("#zones .zone")) {
    z.classList.toggle("reserved", reserved.has(Number(z.dataset.zone)));
  }
}

function fillTable(id, rows) {
  const body = $(id).querySelector("tbody");
  body.replaceChildren(...rows.map((cells) => {
    const tr = document.createElement("tr");
    tr.dataset.vehicle = cells[0].text;
    for (const c of cells) {
      const td = document.createElement("td");
      td.textContent = c.text;
      if (c.cls) td.className = c.cls;
      tr.appendChild(td);
    }
    return tr;
  }));
}

function nowRsu() {
  // the RSU's clock now, from the plan's time and how long ago it arrived here
  return plan ? plan.t + (performance.now() / 1000 - planAt) : 0;
}

function drawTables() {
  const byId = new Map(vehicles.map((v) => [v.vehicle_id, v]));
  const rows = (plan?.advisories ?? []).map((a) => {
    const v = byId.get(a.vehicle_id);
    const age = stateAgeMs(a);
    return [
      { text: a.vehicle_id }, { text: v?.kind ?? "?" }, { text: a.mode, cls: `mode-${a.mode}` },
      { text: fmt(a.acceleration) }, { text: fmt(a.target_speed) },
      { text: fmt(Math.max(a.valid_until - (live ? nowRsu() : plan.t), 0), 1) }, { text: fmt(age, 0) },
    ];
  });
  fillTable("advisories", rows);
  const ids = new Set([...Object.keys(plan?.phi ?? {}), ...Object.keys(plan?.beta ?? {}), ...Object.keys(plan?.hdv_actions ?? {})]);
  const game = [...ids].sort().map((id) => {
    const alpha = plan.alpha?.[id] ?? [];
    return [
      { text: id }, { text: byId.get(id)?.kind ?? "?" }, { text: fmt(plan.phi?.[id], 3) },
      { text: fmt(alpha[0], 3) }, { text: fmt(alpha[1], 3) }, { text: fmt(alpha[2], 3) },
      { text: fmt(plan.beta?.[id], 3) }, { text: fmt(plan.hdv_actions?.[id]) },
    ];
  });
  fillTable("game", game);
  $("plan-meta").textContent = plan
    ? `tick ${plan.tick}, ${plan.mode}, solve ${fmt(plan.solve_ms, 1)} ms${plan.converged ? "" : ", not converged"}`
    : "no plan yet";
}

function render() {
  drawVehicles();
  drawGantt();
  drawTables();
}

// -- health: the figures, the banner, the charts ---------------------------------------
const series = { t: [], hz: [], solve: [], age: [] };
let planTimes = [];
const charts = [];

function makeCharts() {
  const width = Math.max($("charts").clientWidth - 10, 240);
  const specs = [["tick rate [Hz]", "hz"], ["solve [ms]", "solve"], ["state age at advice [ms]", "age"]];
  for (const [label, key] of specs) {
    const holder = document.createElement("div");
    holder.dataset.chart = key;
    $("charts").appendChild(holder);
    const opts = {
      width, height: 130, legend: { show: false },
      scales: { x: { time: false } },
      axes: [{ label: "s ago", size: 36 }, { label, size: 62, labelSize: 18 }],
      series: [{}, { stroke: "#1f5fbf", width: 1.5 }],
    };
    charts.push([key, new uPlot(opts, [[], []], holder)]);
  }
}

function notePlanFigures(p, arrivedAt) {
  planTimes.push(arrivedAt);
  while (planTimes.length && planTimes[0] < arrivedAt - 1) planTimes.shift();
  const ages = p.advisories.map(stateAgeMs).filter((x) => x !== null && x >= 0 && x < 5000);
  series.t.push(arrivedAt);
  series.hz.push(planTimes.length);
  series.solve.push(p.solve_ms);
  series.age.push(ages.length ? ages.reduce((a, b) => a + b, 0) / ages.length : null);
  while (series.t.length && series.t[0] < arrivedAt - HISTORY_S) for (const k in series) series[k].shift();
}

function drawCharts() {
  const now = series.t.length ? series.t[series.t.length - 1] : 0;
  const ago = series.t.map((t) => t - now);
  for (const [key, chart] of charts) chart.setData([ago, series[key]]);
}

function showHealth(h) {
  $("rsu-id").textContent = h.rsu_id;
  const status = $("status");
  status.textContent = h.status;
  status.dataset.status = h.status;
  const fallbackShare = h.tick ? h.fallback_ticks / h.tick : 0;
  const rejects = Object.values(h.rejects).reduce((a, b) => a + b, 0);
  const stale = h.stale_vehicles ?? vehicles.filter((v) => v.stale).length;
  const transports = Object.entries(h.bus).map(([name, b]) => `${name} ${b.state}`).join(", ");
  const rows = [
    ["tick", h.tick], ["vehicles planned", h.vehicles], ["transports", transports],
    ["planner", h.planner.state + (h.planner.restarts ? ` (${h.planner.restarts} restarts)` : "")],
    ["tick p50 / p99 [ms]", `${fmt(h.tick_ms_p50, 1)} / ${fmt(h.tick_ms_p99, 1)}`],
    ["solve p50 / p99 [ms]", `${fmt(h.solve_ms_p50, 1)} / ${fmt(h.solve_ms_p99, 1)}`],
    ["overruns", h.overruns], ["late ticks", h.late_ticks],
    ["fallback share", `${(100 * fallbackShare).toFixed(1)} %`],
    ["states accepted", h.states_accepted], ["states rejected", rejects], ["stale vehicles", stale],
    ["quarantined", Object.keys(h.quarantined).length], ["WebSocket clients", h.ws_clients],
  ];
  $("health").querySelector("tbody").replaceChildren(...rows.map(([k, v]) => {
    const tr = document.createElement("tr");
    tr.dataset.figure = k;
    tr.innerHTML = "<td></td><td></td>";
    tr.children[0].textContent = k;
    tr.children[1].textContent = String(v);
    return tr;
  }));
  $("figures").textContent = `${h.transports} · up ${(h.uptime_s / 60).toFixed(1)} min · ${h.vehicles} vehicles`;
  const problems = [...h.degraded];
  if (plan && plan.mode === "fallback") problems.unshift("the last plan is a fallback");
  if (stale) problems.push(`${stale} stale vehicle${stale > 1 ? "s" : ""}`);
  const banner = $("banner");
  banner.hidden = problems.length === 0;
  banner.textContent = problems.length ? `Degraded: ${problems.join("; ")}` : "";
}

function showApiError(err) {
  // a refused token says what to do; anything else, that the RSU does not answer
  showError(err.message.includes("401") || err.message.includes("403")
    ? "this RSU needs a read token: open this page as /?token=YOUR_TOKEN"
    : `no answer from the RSU: ${err.message}`);
}

function showError(text) {
  const banner = $("banner");
  banner.hidden = false;
  banner.textContent = text;
  $("status").textContent = "down";
  $("status").dataset.status = "down";
}

// -- live: poll the vehicles and the health, take the plans as they come ----------------
let socket = null;

function openSocket() {
  const url = new URL("v1/ws", base);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (token) url.searchParams.set("access_token", token);
  socket = new WebSocket(url);
  socket.onmessage = (event) => {
    if (!live) return;
    plan = JSON.parse(event.data);
    planAt = performance.now() / 1000;
    notePlanFigures(plan, planAt);
  };
  socket.onclose = () => {
    socket = null;
    if (live) setTimeout(openSocket, 1000); // the RSU restarts: reconnect
  };
}

async function pollVehicles() {
  if (live) {
    try {
      vehicles = await getJSON("v1/vehicles");
      noteStates();
      render();
    } catch (err) {
      showError(`no answer from the RSU: ${err.message}`);
    }
  }
  setTimeout(pollVehicles, VEHICLE_POLL_MS);
}

async function pollHealth() {
  if (live) {
    try {
      showHealth(await getJSON("v1/health"));
      drawCharts();
    } catch (err) {
      showApiError(err);
    }
  }
  setTimeout(pollHealth, HEALTH_POLL_MS);
}

// -- replay: a recording (apg rsu --record, apg experiment replay --recording) ----------
let frames = [];
let playing = null;

function showFrame(k) {
  const f = frames[k];
  if (!f) return;
  vehicles = f.vehicles;
  noteStates();
  if (f.plan) plan = f.plan;
  $("replay-scrub").value = k;
  $("replay-time").textContent = `${(f.t - frames[0].t).toFixed(1)} s of ${(frames[frames.length - 1].t - frames[0].t).toFixed(1)} s`;
  $("clock").textContent = `replay, frame ${k + 1}/${frames.length}`;
  render();
}

async function loadRecording(file) {
  const lines = (await file.text()).split("\n").filter((l) => l.trim());
  const header = JSON.parse(lines[0]);
  if (header.format !== "apg-recording/1") {
    showError(`${file.name}: not an apg-recording/1 file`);
    return;
  }
  live = false;
  frames = lines.slice(1).map((l) => JSON.parse(l));
  map = header.intersection;
  drawMap();
  $("rsu-id").textContent = header.rsu_id ?? header.source ?? "";
  $("replay").hidden = false;
  $("replay-scrub").max = Math.max(frames.length - 1, 0);
  $("status").textContent = "replay";
  $("status").dataset.status = "replay";
  $("banner").hidden = true;
  plan = null;
  showFrame(0);
}

function togglePlay() {
  if (playing) {
    clearInterval(playing);
    playing = null;
    $("replay-play").textContent = "play";
    return;
  }
  $("replay-play").textContent = "pause";
  playing = setInterval(() => {
    const k = Number($("replay-scrub").value) + 1;
    if (k >= frames.length) return togglePlay();
    showFrame(k);
  }, 100);
}

async function backToLive() {
  if (playing) togglePlay();
  live = true;
  frames = [];
  plan = null;
  $("replay").hidden = true;
  $("replay-file").value = "";
  $("clock").textContent = "live";
  map = await getJSON("v1/intersection");
  drawMap();
  if (!socket) openSocket();
}

// -- start --------------------------------------------------------------------------------
async function connect() {
  try {
    map = await getJSON("v1/intersection");
  } catch (err) {
    showApiError(err);
    setTimeout(connect, 2000);
    return;
  }
  drawMap();
  openSocket();
  pollVehicles();
  pollHealth();
  document.body.dataset.ready = "true";
}

$("replay-file").addEventListener("change", (e) => e.target.files[0] && loadRecording(e.target.files[0]));
$("replay-scrub").addEventListener("input", (e) => {
  if (playing) togglePlay();
  showFrame(Number(e.target.value));
});
$("replay-play").addEventListener("click", togglePlay);
$("replay-live").addEventListener("click", backToLive);
makeCharts();
$("clock").textContent = "live";
connect();
