// The operator's console page. Everything it shows comes from one
// Server-Sent Events stream of the local console process; everything it
// does is a POST to it, which signs. No framework, nothing from outside.
"use strict";

const TOKEN = document.querySelector('meta[name="mxd-token"]').content;
const SVG_NS = "http://www.w3.org/2000/svg";
const M_PER_DEG = 111320;

let S;
function reset() {
  S = {
    lastSeq: null,
    plan: null,
    routeChanges: 0,
    candidates: new Map(),
    health: new Map(),
    bit: null,
    track: [],
    telemetry: null,
    origin: null,
    state: null,
  };
  for (const id of ["timeline", "alerts", "events", "results"]) el(id).replaceChildren();
  el("candidates").tBodies[0].replaceChildren();
  el("bit").tBodies[0].replaceChildren();
  el("health").tBodies[0].replaceChildren();
  el("bit-overall").textContent = "—";
  el("bit-overall").className = "verdict";
  scheduleDraw();
}

function el(id) { return document.getElementById(id); }
function make(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}
function svg(tag, attrs) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  return e;
}
function clock(ms) {
  const d = new Date(ms);
  const p = (n, w) => String(n).padStart(w || 2, "0");
  return `${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}.${p(d.getMilliseconds(), 3)}`;
}
function prepend(list, li, max) {
  list.insertBefore(li, list.firstChild);
  while (list.children.length > (max || 500)) list.removeChild(list.lastChild);
}
function timed(ms, text, cls) {
  const li = make("li", cls ? { class: cls } : {});
  li.append(make("span", { class: "time" }, clock(ms)), document.createTextNode(text));
  return li;
}

// ---- the stream ------------------------------------------------------

function connect() {
  const source = new EventSource("/api/stream");
  source.onmessage = (m) => take(JSON.parse(m.data));
  source.onerror = () => {
    el("link").textContent = "console process unreachable";
    el("link").className = "link down";
  };
}

function take(m) {
  switch (m.type) {
    case "hello": reset(); break;
    case "link": link(m); break;
    case "event": event(m); break;
    case "telemetry": telemetry(m); break;
    case "track": S.track = m.points.map((p) => ({ lat: p[0], lon: p[1], alt: p[2] })); setOrigin(S.track[0]); scheduleDraw(); break;
    case "result": result(m); break;
  }
}

function link(m) {
  const l = el("link");
  l.dataset.connected = m.connected ? "yes" : "no";
  if (m.connected) {
    l.textContent = "link up";
    l.className = "link up";
    const w = m.welcome || {};
    if (w.skipped) gap(w.skipped[0], w.skipped[1], "acknowledged by another ground station before this console joined");
    if (w.refused_pending > 0) prepend(el("events"), make("li", { class: "gap" }, `${w.refused_pending} events refused while the daemon's queue was full`));
  } else {
    l.textContent = `link down: ${m.reason || ""}`;
    l.className = "link down";
  }
}

function gap(a, b, why) {
  prepend(el("events"), make("li", { class: "gap", "data-gap": `${a}-${b}` }, `gap: events ${a}..${b} not received (${why})`));
}

function event(m) {
  if (S.lastSeq !== null && m.seq > S.lastSeq + 1) gap(S.lastSeq + 1, m.seq - 1, "not delivered");
  if (S.lastSeq === null || m.seq > S.lastSeq) S.lastSeq = m.seq;
  const e = m.event;
  let text = e.kind;
  switch (e.kind) {
    case "state_changed":
      text = `state ${e.from} → ${e.to}`;
      prepend(el("timeline"), timed(m.time_ms, `${e.from} → ${e.to}`));
      setState(e.to);
      break;
    case "bit_report":
      text = `BIT ${e.overall}`;
      bit(e);
      break;
    case "alert":
      text = `${e.severity} ${e.alert}: ${e.message}`;
      prepend(el("alerts"), timed(m.time_ms, `${e.alert}: ${e.message}`, `sev-${e.severity}`));
      break;
    case "health_changed":
      text = `health ${e.component} ${e.color}: ${e.reason}`;
      S.health.set(e.component, e);
      health();
      break;
    case "command_result":
      text = `command ${e.command_id.operator_id}#${e.command_id.counter} ${e.status} by the ${e.stage}: ${e.reason}`;
      break;
    case "target_candidate":
      text = `candidate ${e.candidate_id} ${e.class} ${e.status} (${Math.round(e.confidence * 100)} %)`;
      S.candidates.set(e.candidate_id, e);
      candidates();
      break;
    case "plan":
      text = `plan ${e.mission_id} (${e.source}): ${e.route.length} route points, ${e.fences.length} fences`;
      if (S.plan && JSON.stringify(S.plan.route) !== JSON.stringify(e.route)) S.routeChanges += 1;
      S.plan = e;
      setOrigin(e.return_point);
      break;
    case "overflow":
      text = `OVERFLOW: ${e.refused} events refused while the queue was full`;
      break;
  }
  prepend(el("events"), timed(m.time_ms, `#${m.seq} ${text}`));
  scheduleDraw();
}

function setState(s) {
  if (!s) return;
  S.state = s;
  el("state").textContent = s;
  el("state").dataset.state = s;
}

function bit(e) {
  S.bit = e;
  const o = el("bit-overall");
  o.textContent = e.overall;
  o.className = `verdict ${e.overall}`;
  const body = el("bit").tBodies[0];
  body.replaceChildren();
  for (const l of e.lines) {
    const tr = make("tr", { "data-item": l.item });
    tr.append(make("td", {}, l.item), make("td", { class: `verdict ${l.verdict}` }, l.verdict), make("td", {}, l.reason));
    body.append(tr);
  }
}

function health() {
  const body = el("health").tBodies[0];
  body.replaceChildren();
  for (const [c, h] of [...S.health.entries()].sort()) {
    const tr = make("tr", { "data-component": c });
    tr.append(make("td", {}, c), make("td", { class: `c-${h.color}` }, h.color), make("td", {}, h.reason));
    body.append(tr);
  }
}

function telemetry(m) {
  const t = m.overlay;
  S.telemetry = t;
  setState(t.state);
  if (t.lat_deg !== null && t.lon_deg !== null) {
    const last = S.track[S.track.length - 1];
    if (!last || last.lat !== t.lat_deg || last.lon !== t.lon_deg) S.track.push({ lat: t.lat_deg, lon: t.lon_deg, alt: t.alt_rel_m });
    setOrigin({ lat_deg: t.lat_deg, lon_deg: t.lon_deg });
  }
  const f = (v, d, u) => (v === null || v === undefined ? "—" : `${v.toFixed(d)}${u}`);
  el("status").textContent = `${t.mode || "—"} | ${t.armed ? "ARMED" : "disarmed"} | alt ${f(t.alt_rel_m, 1, " m")} above home | battery ${f(t.battery_pct, 0, " %")} | ${clock(m.time_ms)}`;
  scheduleDraw();
}

function candidates() {
  const body = el("candidates").tBodies[0];
  body.replaceChildren();
  for (const c of S.candidates.values()) {
    const tr = make("tr", { "data-id": c.candidate_id, "data-status": c.status });
    const where = make("td", {}, whereOf(c));
    const act = make("td");
    for (const [label, kind, cls] of [["Confirm", "confirm_target", "confirm"], ["Reject", "reject_target", "reject"], ["Follow", "follow", "follow"]]) {
      const b = make("button", { class: cls }, label);
      b.disabled = c.status !== "candidate" && kind !== "follow";
      b.onclick = () => send(b, { kind, candidate_id: c.candidate_id });
      act.append(b);
    }
    tr.append(make("td", {}, c.candidate_id), make("td", {}, c.class), make("td", {}, `${Math.round(c.confidence * 100)} %`), where, make("td", {}, c.status), act);
    body.append(tr);
  }
}

function whereOf(c) {
  const t = S.telemetry;
  if (!t || t.lat_deg === null) return `${c.lat_deg.toFixed(6)}, ${c.lon_deg.toFixed(6)}`;
  const n = (c.lat_deg - t.lat_deg) * M_PER_DEG;
  const e = (c.lon_deg - t.lon_deg) * M_PER_DEG * Math.cos((t.lat_deg * Math.PI) / 180);
  const dirs = ["N", "NE", "E", "SE", "S", "SW", "W", "NW"];
  const bearing = (Math.atan2(e, n) * 180) / Math.PI;
  return `${Math.round(Math.hypot(n, e))} m ${dirs[Math.round(((bearing + 360) % 360) / 45) % 8]}`;
}

function result(m) {
  const r = m.result;
  const kind = m.action.kind;
  // The daemon publishes proposals and confirmations; a rejection it took
  // is known here from its answer.
  const c = S.candidates.get(m.action.candidate_id);
  if (r && r.status === "accepted" && kind === "reject_target" && c) { c.status = "rejected"; candidates(); scheduleDraw(); }
  let li;
  if (r) {
    const status = r.status;
    li = make("li", { class: status, "data-action": kind, "data-status": status });
    li.append(
      make("span", { class: "time" }, clock(Date.now())),
      document.createTextNode(`${kind}${m.action.candidate_id ? " " + m.action.candidate_id : ""}: ${status} by the ${r.stage}${r.code ? " [" + r.code + "]" : ""}: ${r.reason}`),
      make("div", { class: "hash", title: "SHA-256 of the audit line recording this decision" }, `audit ${r.audit_hash || "(not yet written)"}`),
    );
  } else {
    li = make("li", { class: "error", "data-action": kind, "data-status": "error" });
    li.append(make("span", { class: "time" }, clock(Date.now())), document.createTextNode(`${kind}: ${m.error}`));
  }
  prepend(el("results"), li, 100);
}

// ---- commands --------------------------------------------------------

async function send(button, action) {
  const rationale = el("rationale").value.trim();
  if (!rationale) {
    result({ action, error: "a rationale is required (it goes into the audit log)" });
    el("rationale").focus();
    return;
  }
  button.disabled = true;
  button.classList.add("busy");
  try {
    const r = await fetch("/api/command", {
      method: "POST",
      headers: { "content-type": "application/json", "x-mxd-console-token": TOKEN },
      body: JSON.stringify({ action, rationale }),
    });
    if (!r.ok) result({ action, error: `${r.status} ${(await r.json().catch(() => ({}))).error || r.statusText}` });
  } catch (e) {
    result({ action, error: String(e) });
  } finally {
    button.disabled = false;
    button.classList.remove("busy");
  }
}

for (const b of document.querySelectorAll("button[data-kind]")) {
  b.onclick = () => {
    const kind = b.dataset.kind;
    const action = { kind };
    if (kind === "override_battery") action.floor_pct = Number(el("floor").value);
    // A launch names the mission and an acknowledgement the BIT report the
    // operator saw: the signature is bound to them, not to whatever is next.
    if (kind === "launch") action.mission_sha256 = S.bit ? S.bit.mission_sha256 : "";
    if (kind === "acknowledge_degraded_bit") action.bit_report_id = S.bit ? S.bit.report_id : "";
    send(b, action);
  };
}

// ---- the map ---------------------------------------------------------

function setOrigin(p) {
  if (S.origin || !p) return;
  const lat = p.lat_deg ?? p.lat;
  const lon = p.lon_deg ?? p.lon;
  if (lat === undefined || lat === null) return;
  S.origin = { lat, lon, kx: M_PER_DEG * Math.cos((lat * Math.PI) / 180) };
}

// Local metres, east and north of the origin.
function en(lat, lon) {
  return [(lon - S.origin.lon) * S.origin.kx, (lat - S.origin.lat) * M_PER_DEG];
}

let drawPending = false;
function scheduleDraw() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => { drawPending = false; draw(); });
}
window.addEventListener("resize", scheduleDraw);

function draw() {
  const map = el("map");
  const W = map.clientWidth || 800;
  const H = map.clientHeight || 600;
  map.setAttribute("viewBox", `0 0 ${W} ${H}`);
  for (const id of ["tiles", "grid", "fences", "waypoints", "points", "candidates-map", "vehicle-layer"]) el(id).replaceChildren();
  if (!S.origin) { el("route").setAttribute("points", ""); el("track").setAttribute("points", ""); return; }
  const pts = [];
  const p = S.plan;
  if (p) {
    for (const f of p.fences) {
      if (f.vertices) for (const v of f.vertices) pts.push(en(v[0], v[1]));
      if (f.center) { const c = en(f.center[0], f.center[1]); pts.push([c[0] - f.radius_m, c[1] - f.radius_m], [c[0] + f.radius_m, c[1] + f.radius_m]); }
    }
    for (const q of [...p.route, ...p.waypoints, ...p.rally, p.return_point]) pts.push(en(q.lat_deg, q.lon_deg));
  }
  for (const c of S.candidates.values()) pts.push(en(c.lat_deg, c.lon_deg));
  for (const t of S.track) pts.push(en(t.lat, t.lon));
  let [minE, maxE, minN, maxN] = [Infinity, -Infinity, Infinity, -Infinity];
  for (const [e, n] of pts) { minE = Math.min(minE, e); maxE = Math.max(maxE, e); minN = Math.min(minN, n); maxN = Math.max(maxN, n); }
  if (!isFinite(minE)) { minE = -50; maxE = 50; minN = -50; maxN = 50; }
  const span = Math.max(maxE - minE, maxN - minN, 100) * 1.15;
  const cE = (minE + maxE) / 2, cN = (minN + maxN) / 2;
  const k = Math.min(W, H) / span;
  const X = (e) => W / 2 + (e - cE) * k;
  const Y = (n) => H / 2 - (n - cN) * k;
  const xy = (lat, lon) => { const [e, n] = en(lat, lon); return [X(e), Y(n)]; };

  tiles(W, H, k, X, Y, cE, cN);
  grid(W, H, k, X, Y, cE, cN);

  if (p) {
    for (const f of p.fences) {
      let shape;
      if (f.vertices) shape = svg("polygon", { points: f.vertices.map((v) => xy(v[0], v[1]).join(",")).join(" ") });
      else { const [x, y] = xy(f.center[0], f.center[1]); shape = svg("circle", { cx: x, cy: y, r: f.radius_m * k }); }
      shape.setAttribute("class", `fence ${f.kind}`);
      el("fences").append(shape);
    }
    const route = el("route");
    route.setAttribute("points", p.route.map((q) => xy(q.lat_deg, q.lon_deg).join(",")).join(" "));
    route.dataset.count = p.route.length;
    route.dataset.changes = S.routeChanges;
    route.dataset.latlon = JSON.stringify(p.route.map((q) => [q.lat_deg, q.lon_deg]));
    for (const w of p.waypoints) {
      const [x, y] = xy(w.lat_deg, w.lon_deg);
      const g = svg("g", { class: "waypoint", "data-id": w.id });
      g.append(svg("circle", { cx: x, cy: y, r: 5 }));
      const t = svg("text", { x: x + 7, y: y - 6, class: "label" }); t.textContent = String(w.id); g.append(t);
      el("waypoints").append(g);
    }
    const rp = p.return_point; const [rx, ry] = xy(rp.lat_deg, rp.lon_deg);
    el("points").append(svg("rect", { id: "return-point", class: "return", x: rx - 6, y: ry - 6, width: 12, height: 12 }));
    const rt = svg("text", { x: rx + 8, y: ry + 14, class: "label" }); rt.textContent = "return"; el("points").append(rt);
    for (const r of p.rally) {
      const [x, y] = xy(r.lat_deg, r.lon_deg);
      el("points").append(svg("polygon", { class: "rally", points: `${x},${y - 8} ${x - 7},${y + 5} ${x + 7},${y + 5}` }));
    }
  }
  el("track").setAttribute("points", S.track.map((t) => xy(t.lat, t.lon).map((v) => v.toFixed(1)).join(",")).join(" "));
  for (const c of S.candidates.values()) {
    const [x, y] = xy(c.lat_deg, c.lon_deg);
    el("candidates-map").append(svg("rect", { class: `candidate ${c.status}`, "data-id": c.candidate_id, x: x - 6, y: y - 6, width: 12, height: 12 }));
    const t = svg("text", { x: x + 8, y: y + 4, class: "label" }); t.textContent = `${c.candidate_id} ${c.class}`; el("candidates-map").append(t);
  }
  const t = S.telemetry;
  if (t && t.lat_deg !== null && t.lon_deg !== null) {
    const [x, y] = xy(t.lat_deg, t.lon_deg);
    el("vehicle-layer").append(svg("circle", { id: "vehicle", cx: x, cy: y, r: 7, "data-lat": t.lat_deg, "data-lon": t.lon_deg }));
  }
}

// Lines every 1, 2 or 5 × 10^n metres, at least 60 px apart, a north mark
// and what one square is.
function grid(W, H, k, X, Y, cE, cN) {
  let step = 1;
  for (const m of [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000]) { step = m; if (m * k >= 60) break; }
  const g = el("grid");
  const e0 = Math.floor((cE - W / 2 / k) / step) * step, e1 = cE + W / 2 / k;
  const n0 = Math.floor((cN - H / 2 / k) / step) * step, n1 = cN + H / 2 / k;
  for (let e = e0; e <= e1; e += step) g.append(svg("line", { class: "gridline", x1: X(e), y1: 0, x2: X(e), y2: H }));
  for (let n = n0; n <= n1; n += step) g.append(svg("line", { class: "gridline", x1: 0, y1: Y(n), x2: W, y2: Y(n) }));
  const north = svg("text", { x: W - 24, y: 22, class: "north" }); north.textContent = "N ↑"; g.append(north);
  el("scale").textContent = `grid ${step >= 1000 ? step / 1000 + " km" : step + " m"} · origin ${S.origin.lat.toFixed(5)}, ${S.origin.lon.toFixed(5)}`;
  el("scale").dataset.step = step;
}

// Web-Mercator tiles from the console's tiles folder, when it has one.
function tiles(W, H, k, X, Y, cE, cN) {
  if (document.querySelector('meta[name="mxd-tiles"]').content !== "yes") return;
  const lat0 = S.origin.lat;
  const z = Math.max(0, Math.min(20, Math.round(Math.log2((156543.03 * Math.cos((lat0 * Math.PI) / 180) * k)))));
  const n = 2 ** z;
  const lonOf = (e) => S.origin.lon + e / S.origin.kx;
  const latOf = (nm) => S.origin.lat + nm / M_PER_DEG;
  const tx = (lon) => Math.floor(((lon + 180) / 360) * n);
  const ty = (lat) => { const r = (lat * Math.PI) / 180; return Math.floor(((1 - Math.log(Math.tan(r) + 1 / Math.cos(r)) / Math.PI) / 2) * n); };
  const lonT = (x) => (x / n) * 360 - 180;
  const latT = (y) => (Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / n))) * 180) / Math.PI;
  const x0 = tx(lonOf(cE - W / 2 / k)), x1 = tx(lonOf(cE + W / 2 / k));
  const y0 = ty(latOf(cN + H / 2 / k)), y1 = ty(latOf(cN - H / 2 / k));
  if ((x1 - x0 + 1) * (y1 - y0 + 1) > 100) return;
  for (let x = x0; x <= x1; x++) for (let y = y0; y <= y1; y++) {
    const [ea, na] = en(latT(y), lonT(x));
    const [eb, nb] = en(latT(y + 1), lonT(x + 1));
    el("tiles").append(svg("image", { href: `/tiles/${z}/${x}/${y}.png`, x: X(ea), y: Y(na), width: X(eb) - X(ea), height: Y(nb) - Y(na), preserveAspectRatio: "none" }));
  }
}

reset();
connect();
