// The densepack operator console: plain JS over the REST API (/api) and the event WebSocket.
"use strict";

const ACTIVE = ["perceiving", "planning", "awaiting_approval", "executing", "verifying"];
const TOKEN_KEY = "densepack-token";
const $ = (id) => document.getElementById(id);

const ui = {
  station: null,       // last GET /api/station
  shownOrder: null,    // order whose results are shown
  orders: [],
  catalog: [],
  progress: [],        // [{generation, best, sigma}] of the plan being made
  progressKey: null,   // `${order_id}:${k}` the progress belongs to
  drawPending: false,
  lastRunning: null,   // the running order the results last followed
  requests: { station: 0, results: 0 },  // sequence numbers: an older response never paints over a newer one
  shown: { station: 0, results: 0 },
  error: null,         // the banner's {source: "poll" | "action", state: the station's state when it came}
  viewerPort: undefined,  // the 3D view's port from /api/health: undefined until it answers, null when off
};

/** A sequence number for a refresh of `what`, and whether its response is still the newest. */
function request(what) { return ++ui.requests[what]; }
function newest(what, seq) {
  if (seq < ui.shown[what]) return false;
  ui.shown[what] = seq;
  return true;
}

// --- HTTP ---------------------------------------------------------------------------------------
function token() { return sessionStorage.getItem(TOKEN_KEY) || ""; }

async function api(path, options = {}) {
  const headers = { "Content-Type": "application/json", ...(options.headers || {}) };
  if (token()) headers.Authorization = `Bearer ${token()}`;
  const response = await fetch(`/api${path}`, { ...options, headers });
  const body = response.status === 204 ? null : await response.json().catch(() => null);
  if (!response.ok) {
    const detail = body && body.detail ? (typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail)) : response.statusText;
    const message = response.status === 401 ? "The API needs a token: enter it above." : `${response.status}: ${detail}`;
    throw new Error(message);
  }
  return body;
}

/** The error banner. A failed poll's error stays until a poll succeeds; any other (a refused
 * action, a failed refresh) until something succeeds or the station moves on from that state. */
function showError(err, source = "action") {
  const box = $("error");
  box.textContent = err ? String(err.message || err) : "";
  box.hidden = !err;
  ui.error = err ? { source, state: ui.station ? ui.station.state : null } : null;
}

async function guarded(fn) {
  try {
    await fn();
    if (ui.error && ui.error.source !== "poll") showError(null);  // the station may still be unreachable
  } catch (err) { showError(err); }
}

// --- catalog and the order form -----------------------------------------------------------------
async function loadCatalog() {
  ui.catalog = await api("/catalog");
  const chips = $("catalog");
  chips.replaceChildren(...ui.catalog.map((o) => {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = o.id;
    b.title = `${o.volume_cm3.toFixed(0)} cm³, ${o.extents_mm.map((v) => v.toFixed(0)).join(" × ")} mm`;
    b.addEventListener("click", () => {
      const items = parseItems();
      if (!items.includes(o.id)) items.push(o.id);  // each catalog id is one object
      $("items").value = items.join(", ");
    });
    return b;
  }));
  const sequences = await api("/sequences");
  const preset = $("preset");
  preset.replaceChildren(preset.options[0]);
  for (const [name, ids] of Object.entries(sequences)) {
    const opt = document.createElement("option");
    opt.value = ids.join(", ");
    opt.textContent = `${name} (${ids.length} objects)`;
    preset.append(opt);
  }
}

function parseItems() {
  return $("items").value.split(/[\s,]+/).map((s) => s.trim()).filter(Boolean);
}

async function submitOrder(event) {
  event.preventDefault();
  await guarded(async () => {
    const order = await api("/orders", {
      method: "POST",
      body: JSON.stringify({ items: parseItems(), sequencing: $("sequencing").value, mode: $("mode").value }),
    });
    ui.shownOrder = order.id;
    await refreshOrders();
  });
}

// --- queue --------------------------------------------------------------------------------------
async function refreshOrders() {
  // every order still to run, and the newest 50 of all: the list is paged (newest 100 by default)
  const [open, recent] = await Promise.all([api("/orders?status=queued&status=running&limit=1000"), api("/orders?limit=50")]);
  const byId = new Map([...open, ...recent].map((o) => [o.id, o]));
  ui.orders = [...byId.values()].sort((a, b) => a.id - b.id);
  const rows = ui.orders.slice().reverse().map((o) => {
    const tr = document.createElement("tr");
    tr.dataset.order = o.id;
    tr.className = `order-${o.status}`;
    for (const text of [o.id, o.items.join(", "), o.mode, o.status]) {
      const td = document.createElement("td");
      td.textContent = text;
      tr.append(td);
    }
    if (o.detail) tr.title = o.detail;  // why it failed, or that it was interrupted
    const td = document.createElement("td");
    if (o.status === "queued" || o.status === "running") {
      const b = document.createElement("button");
      b.className = "link";
      b.textContent = "cancel";
      b.addEventListener("click", (e) => { e.stopPropagation(); guarded(() => api(`/orders/${o.id}/cancel`, { method: "POST" }).then(refreshOrders)); });
      td.append(b);
    }
    tr.append(td);
    tr.addEventListener("click", () => { ui.shownOrder = o.id; refreshResults().catch(showError); });
    return tr;
  });
  $("queue").tBodies[0].replaceChildren(...rows);
  if (ui.shownOrder === null && ui.orders.length) ui.shownOrder = ui.orders[ui.orders.length - 1].id;
  await refreshResults();
}

// --- station ------------------------------------------------------------------------------------
async function refreshStation() {
  const seq = request("station");
  const s = await api("/station");
  if (!newest("station", seq)) return;
  ui.station = s;
  if (ui.error && ui.error.source !== "poll" && ui.error.state !== s.state) showError(null);  // moved on
  const state = $("state");
  state.textContent = s.state.replace("_", " ");
  state.className = `badge ${s.state}`;
  state.dataset.state = s.state;
  $("order-id").textContent = s.order_id ?? "–";
  $("k").textContent = s.k === null ? "–" : String(s.k + 1);
  $("phase").textContent = s.phase ?? "–";
  $("fault").hidden = !s.fault;
  $("fault").textContent = s.fault ? `fault: ${s.fault} — check the station, then resume (re-perceives) or abort` : "";
  const running = s.order_id !== null;
  const allowed = {
    approve: s.state === "awaiting_approval",
    reject: s.state === "awaiting_approval",
    step: running && s.mode === "step" && s.held,
    pause: ACTIVE.includes(s.state),
    resume: s.state === "paused" || s.state === "faulted",
    abort: running && (ACTIVE.includes(s.state) || ["idle", "starting", "paused", "faulted"].includes(s.state)),
  };
  for (const [action, ok] of Object.entries(allowed)) $(action).disabled = !ok;
  const started = running && s.order_id !== ui.lastRunning;
  if (started && !s.last_plan) {  // a new order: the last order's plan is not this one's
    showPlan({});
    // the chart too, unless this order's first progress has already come in on the stream
    if (!String(ui.progressKey).startsWith(`${s.order_id}:`)) { ui.progress = []; ui.progressKey = null; scheduleDraw(); }
  }
  // while object k is perceived or planned, last_plan is object k-1's (or k's rejected one): it
  // is not the current plan, and it read as one until the next plan came. Held in planning (step
  // mode), the plan is made and waits for a step
  const stale = s.state === "perceiving" || (s.state === "planning" && !s.held);
  if (s.last_plan && !stale) showPlan(s.last_plan);
  else if (running && stale) showPlan({});
  if (running && ui.progressKey === null) {  // page opened mid-order
    ui.progressKey = `${s.order_id}:${s.k}`;
    // while object k is perceived or planned, last_plan is object k-1's: its history is not this chart's
    if (s.last_plan && !["perceiving", "planning"].includes(s.state)) chartFromHistory(s.last_plan);
    else { ui.progress = []; scheduleDraw(); }
  }
  // follow an order when it starts, but leave the operator on whichever order they clicked since
  if (started) { ui.shownOrder = s.order_id; refreshResults().catch(showError); }
  ui.lastRunning = running ? s.order_id : null;
}

async function pollStation() {
  try {
    await refreshStation();
    if (ui.error && ui.error.source === "poll") showError(null);
  } catch (err) {
    // a stale panel must not look live: say why, and offer no action on it
    showError(err, "poll");
    $("state").textContent = "unknown"; $("state").className = "badge off"; $("state").dataset.state = "unknown";
    document.querySelectorAll("[data-action]").forEach((b) => { b.disabled = true; });
  }
}

async function act(action) {
  await guarded(async () => {
    await api(`/station/${action}`, { method: "POST" });
    await refreshStation();
  });
}

function showPlan(plan) {
  // a pose other than the search's best: the lookahead preferred it, or the arm could not make those before it
  const rank = plan.search_rank ? `, the search's pose ${plan.search_rank + 1} by score` : "";
  $("plan-object").textContent = plan.object_id ? `${plan.object_id} (${plan.planner}, ${plan.feasible ? "feasible" : "infeasible"}${rank})` : "";
  $("plan-object").title = plan.lookahead_volume == null ? "" : `lookahead: ${(plan.lookahead_volume * 1e6).toFixed(0)} cm3 of the next objects fit after this pose`;
  const rows = Object.entries(plan.terms || {}).map(([term, value]) => {
    const tr = document.createElement("tr");
    const a = document.createElement("td"); a.textContent = term;
    const b = document.createElement("td"); b.className = "num"; b.textContent = Number(value).toFixed(4);
    tr.append(a, b);
    return tr;
  });
  $("terms").tBodies[0].replaceChildren(...rows);
  $("score").textContent = plan.score === undefined ? "–" : Number(plan.score).toFixed(4);
  $("score").className = "num";
}

function chartFromHistory(plan) {
  // a finished plan carries its whole convergence history: the chart's authoritative series
  if (!plan.history || !plan.history.length) return;
  const last = ui.progress.length ? ui.progress[ui.progress.length - 1].sigma : null;
  ui.progress = plan.history.map((best, i) => ({ generation: i + 1, best, sigma: null }));
  ui.progress[ui.progress.length - 1].sigma = last;
  scheduleDraw();
}

// --- convergence chart --------------------------------------------------------------------------
function scheduleDraw() {
  if (ui.drawPending) return;
  ui.drawPending = true;
  requestAnimationFrame(() => { ui.drawPending = false; drawChart(); });
}

function drawChart() {
  const canvas = $("chart");
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, pad = 34;
  ctx.clearRect(0, 0, w, h);
  const pts = ui.progress.filter((p) => Number.isFinite(p.best));
  ctx.strokeStyle = "#d8dde2"; ctx.strokeRect(pad, 6, w - pad - 6, h - pad);
  if (pts.length === 0) return;
  const gMax = Math.max(10, pts[pts.length - 1].generation);
  const lo = Math.min(...pts.map((p) => p.best)), hi = Math.max(...pts.map((p) => p.best));
  // penalties make the first scores orders of magnitude above the optimum: a log scale above it
  const lift = (v) => Math.log10(1 + v - lo);
  const span = lift(hi) || 1;
  const x = (g) => pad + ((w - pad - 6) * g) / gMax;
  const y = (v) => 6 + (h - pad) * (1 - lift(v) / span);
  ctx.strokeStyle = "#2a9d8f"; ctx.lineWidth = 2; ctx.beginPath();
  pts.forEach((p, i) => (i ? ctx.lineTo(x(p.generation), y(p.best)) : ctx.moveTo(x(p.generation), y(p.best))));
  ctx.stroke();
  ctx.fillStyle = "#66707a"; ctx.font = "11px system-ui";
  ctx.fillText(hi.toFixed(3), 2, 14); ctx.fillText(lo.toFixed(3), 2, h - pad + 4);
  ctx.fillText("generation", w / 2 - 25, h - 8); ctx.fillText(String(gMax), w - 26, h - 8);
  const last = pts[pts.length - 1];
  $("chart-caption").textContent = `generation ${last.generation}: best ${last.best.toFixed(4)}` + (last.sigma === null ? "" : `, σ ${last.sigma.toFixed(3)}`);
}

// --- results ------------------------------------------------------------------------------------
const mm = (xyz) => (xyz && xyz.length ? xyz.map((v) => (v * 1000).toFixed(0)).join(", ") : "–");

async function refreshResults() {
  if (ui.shownOrder === null) return;
  const id = ui.shownOrder;
  const seq = request("results");
  const [runs, order] = await Promise.all([api(`/runs/${id}`), api(`/orders/${id}`)]);
  if (ui.shownOrder !== id || !newest("results", seq)) return;  // another order was clicked meanwhile
  $("results-order").textContent = `order ${id} (${order.status})` + (order.detail ? `: ${order.detail}` : "");
  const rows = runs.map((p, i) => {
    const tr = document.createElement("tr");
    tr.className = p.failure ? "failed" : "placed";
    const cells = [i + 1, p.object_id, outcome(p), mm(p.planned_xyz), mm(p.final_xyz),
      p.planner_seconds === undefined ? "–" : p.planner_seconds.toFixed(2),
      p.utilization == null ? "–" : `${(100 * p.utilization).toFixed(1)} %`];
    cells.forEach((text, j) => {
      const td = document.createElement("td");
      td.textContent = text;
      if (j >= 5) td.className = "num";
      if (j === 2 && p.detail) td.title = p.detail;
      tr.append(td);
    });
    return tr;
  });
  $("results").tBodies[0].replaceChildren(...rows);
  const s = order.summary;
  $("summary").textContent = s
    ? `${order.status}: ${s.objects_packed}/${s.objects_total} packed, utilisation ${(100 * s.utilization).toFixed(1)} %, ` +
      `fill density ${(100 * (s.fill_density || 0)).toFixed(1)} %, end to end ${s.end_to_end_success ? "yes" : "no"}`
    : (order.detail ? `${order.status}: ${order.detail}` : "");
  $("summary").dataset.status = order.status;
}

// --- events -------------------------------------------------------------------------------------
// a placement in words: its failure, or placed (an object that fell over after release is placed,
// as the paper counts it, but the operator should see it)
function outcome(p) {
  if (p.failure) return p.failure;
  if (!p.placed) return "not placed";
  return p.fell_over ? "placed, fell over" : "placed";
}

function addTimeline(text, failure = false) {
  const li = document.createElement("li");
  li.textContent = `${new Date().toLocaleTimeString()}  ${text}`;
  if (failure) li.className = "failure";
  const list = $("timeline");
  list.prepend(li);
  while (list.children.length > 300) list.lastChild.remove();
}

function onEvent(e) {
  const key = `${e.order_id}:${e.k}`;
  switch (e.type) {
    case "state":
      addTimeline(`order ${e.order_id} object ${e.k + 1}: ${e.from} → ${e.to}${e.to === "executing" && e.phase ? ` (${e.phase})` : ""}` +
        `${e.fault ? ` (${e.fault})` : ""}`, e.to === "faulted");
      if (e.to === "planning") { ui.progress = []; ui.progressKey = key; scheduleDraw(); }
      refreshStation().catch(showError);
      if (["done", "failed", "aborted"].includes(e.to)) setTimeout(() => refreshOrders().catch(showError), 300);
      break;
    case "progress":
      if (ui.progressKey !== key) { ui.progress = []; ui.progressKey = key; }
      ui.progress.push({ generation: e.generation, best: e.best, sigma: e.sigma });
      scheduleDraw();
      break;
    case "plan":
      addTimeline(`object ${e.k + 1}: plan ${e.feasible ? "ready" : "infeasible"}, score ${Number(e.plan.score).toFixed(3)}`, !e.feasible);
      showPlan(e.plan);
      chartFromHistory(e.plan);
      break;
    case "phase":
      addTimeline(`object ${e.k + 1}: ${e.phase} ${e.failure ? `failed: ${e.failure}` : "done"}`, Boolean(e.failure));
      break;
    case "placement":
      addTimeline(`object ${e.k + 1} (${e.placement.object_id}): ${outcome(e.placement)}`, Boolean(e.placement.failure));
      refreshOrders().catch(showError);
      break;
    case "shutdown":  // the console is going down: the order resumes when it is back
    case "warning":
      addTimeline(`order ${e.order_id} object ${e.k + 1}: ${e.detail}`, true);
      break;
  }
}

function connectEvents() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const query = token() ? `?token=${encodeURIComponent(token())}` : "";
  const ws = new WebSocket(`${proto}://${location.host}/api/events${query}`);
  const badge = $("connection");
  ws.onopen = () => { badge.textContent = "live"; badge.className = "badge on"; };
  ws.onmessage = (m) => onEvent(JSON.parse(m.data));
  ws.onclose = () => {
    badge.textContent = "offline"; badge.className = "badge off";
    setTimeout(connectEvents, 2000);
  };
}

// --- start --------------------------------------------------------------------------------------
async function start() {
  $("token").value = token();
  $("token-form").addEventListener("submit", (e) => {
    e.preventDefault();
    sessionStorage.setItem(TOKEN_KEY, $("token").value.trim());
    location.reload();
  });
  $("preset").addEventListener("change", () => { if ($("preset").value) $("items").value = $("preset").value; });
  $("order-form").addEventListener("submit", submitOrder);
  document.querySelectorAll("[data-action]").forEach((b) => b.addEventListener("click", () => act(b.dataset.action)));
  // a server down at load time must not stop the page: the polls below pick it up when it is back
  await refreshHealth().catch(() => {});
  await guarded(async () => { await loadCatalog(); await refreshOrders(); await refreshStation(); });
  connectEvents();
  setInterval(pollStation, 1500);  // the stream is the fast path; this heals gaps
  setInterval(() => {
    refreshOrders().catch(() => {});
    // the view's port may change when the server restarts (viewer_port 0, or the port taken)
    refreshHealth().catch(() => {});
    if (!ui.catalog.length) loadCatalog().catch(() => {});  // it failed at load time
  }, 5000);
}

async function refreshHealth() {
  const health = await fetch("/api/health").then((r) => r.json());
  const port = health.viewer_port ?? null;
  if (port === ui.viewerPort) return;
  ui.viewerPort = port;
  if (port) $("viewer").src = `${location.protocol}//${location.hostname}:${port}/`;
  $("viewer").hidden = !port;
  $("viewer-off").hidden = Boolean(port);
}

start();
