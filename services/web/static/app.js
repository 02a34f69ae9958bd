// ARCAS web view: the site from above and one wearer's view, drawn from the web service's WebSocket.
// Read-only: the page tells the service only which headset it looks at. No library, no network but
// its own server: it works offline.
"use strict";

const CLASS_COLOURS = { pedestrian: [255, 153, 26], cyclist: [51, 217, 77], car: [64, 128, 255], unknown: [178, 178, 178] };
const PATH_CLASSES = { vehicle: "car", cyclist: "cyclist", pedestrian: "pedestrian" };  // a path group -> its road users' colour
const RISK_COLOURS = { low: "#e6e34d", medium: "#ff9d2e", high: "#ff4d4d" };
const STATE_COLOURS = { calibrated: "#33e64d", collecting: "#4db3ff", drifting: "#ff8c00", failed: "#ff1a1a", uncalibrated: "#cccccc" };
const CONE_RANGE_M = 6;
// The 12 edges of a box by corner index: bottom face 0-3, top face 4-7 (services/web/core.py CORNERS).
const EDGES = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];

const state = { site: null, wearer: null, clouds: {}, view: "site", wearerId: null, ws: null, fitted: false, drawnSite: [], drawnWearer: [] };
const camera = { x: 0, y: 0, scale: 8 }; // site view: the world point at the canvas centre, pixels per metre
window.arcas = state; // for whoever inspects the page (and the tests)

const siteCanvas = document.getElementById("site");
const wearerCanvas = document.getElementById("wearer");
const select = document.getElementById("wearer-select");

// What was drawn, newest last, one entry per track list or hazards frame (for checks against the bus).
function remember(list, key, entry) {
  if (key === null || key === undefined || (list.length && list[list.length - 1].key === key)) return;
  list.push({ key, ...entry });
  if (list.length > 300) list.shift();
}

function rgba(rgb, a) { return `rgba(${rgb[0]},${rgb[1]},${rgb[2]},${a})`; }
function fmt(x, digits = 1) { return x === null || x === undefined ? "–" : Number(x).toFixed(digits); }
function el(tag, text, cls) { const e = document.createElement(tag); if (text !== undefined) e.textContent = text; if (cls) e.className = cls; return e; }

// ---- connection ---------------------------------------------------------------------------------

function connect() {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${scheme}//${location.host}/ws${location.search}`);
  state.ws = ws;
  const link = document.getElementById("link");
  ws.onopen = () => { link.textContent = "live"; link.className = "ok"; sendWearer(); };
  ws.onclose = () => { link.textContent = "disconnected, retrying…"; link.className = "bad"; setTimeout(connect, 1000); };
  ws.onmessage = (event) => {
    const message = JSON.parse(event.data);
    if (message.kind === "site") { state.site = message; updateHeadsetChoice(); drawPanel(); }
    else if (message.kind === "wearer") { if (message.headset === state.wearerId) state.wearer = message; drawWearerPanel(); }
    else if (message.kind === "cloud") { for (const c of message.clouds) state.clouds[c.sensor] = c; }
    requestAnimationFrame(draw);
  };
}

function sendWearer() {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) state.ws.send(JSON.stringify({ wearer: state.view === "wearer" ? state.wearerId : null }));
}

// ---- controls -----------------------------------------------------------------------------------

function show(view) {
  state.view = view;
  document.getElementById("tab-site").classList.toggle("active", view === "site");
  document.getElementById("tab-wearer").classList.toggle("active", view === "wearer");
  siteCanvas.hidden = view !== "site";
  wearerCanvas.hidden = view !== "wearer";
  document.getElementById("site-panel").hidden = view !== "site";
  document.getElementById("wearer-panel").hidden = view !== "wearer";
  document.getElementById("fit").hidden = view !== "site";
  if (view === "wearer" && !state.wearerId && select.options.length > 1) { state.wearerId = select.options[1].value; select.value = state.wearerId; }
  writeHash();
  sendWearer();
  requestAnimationFrame(draw);
}

function writeHash() {
  const hash = state.view === "wearer" && state.wearerId ? `#wearer=${encodeURIComponent(state.wearerId)}` : "";
  history.replaceState(null, "", location.pathname + location.search + hash);
}

function readHash() {
  const match = /wearer=([^&]+)/.exec(location.hash);
  if (match) { state.wearerId = decodeURIComponent(match[1]); state.view = "wearer"; select.value = state.wearerId; }
}

function updateHeadsetChoice() {
  const ids = state.site.headsets.map((h) => h.id);
  if (state.wearerId && !ids.includes(state.wearerId)) ids.push(state.wearerId);
  const have = Array.from(select.options).slice(1).map((o) => o.value);
  if (have.join() === ids.join()) return;
  select.length = 1;
  for (const id of ids) { const o = el("option", id); o.value = id; select.appendChild(o); }
  select.value = state.wearerId || "";
}

document.querySelectorAll(".tab").forEach((b) => b.addEventListener("click", () => show(b.dataset.view)));
select.addEventListener("change", () => { state.wearerId = select.value || null; state.wearer = null; show(state.wearerId ? "wearer" : "site"); });
document.getElementById("fit").addEventListener("click", () => { state.fitted = false; requestAnimationFrame(draw); });

let drag = null;
siteCanvas.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY }; siteCanvas.style.cursor = "grabbing"; });
window.addEventListener("mouseup", () => { drag = null; siteCanvas.style.cursor = "grab"; });
window.addEventListener("mousemove", (e) => {
  if (!drag) return;
  camera.x -= (e.clientX - drag.x) / camera.scale;
  camera.y += (e.clientY - drag.y) / camera.scale;
  drag = { x: e.clientX, y: e.clientY };
  state.fitted = true;
  requestAnimationFrame(draw);
});
siteCanvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const rect = siteCanvas.getBoundingClientRect();
  const before = toWorld(e.clientX - rect.left, e.clientY - rect.top);
  camera.scale = Math.min(200, Math.max(0.5, camera.scale * Math.exp(-e.deltaY * 0.0015)));
  const after = toWorld(e.clientX - rect.left, e.clientY - rect.top);
  camera.x += before[0] - after[0];
  camera.y += before[1] - after[1];
  state.fitted = true;
  requestAnimationFrame(draw);
}, { passive: false });
window.addEventListener("resize", () => requestAnimationFrame(draw));

// ---- the site from above ------------------------------------------------------------------------

function sized(canvas) {
  const ratio = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * ratio) || canvas.height !== Math.round(h * ratio)) {
    canvas.width = Math.round(w * ratio); canvas.height = Math.round(h * ratio);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  return [ctx, w, h];
}

function toScreen(x, y) { return [siteCanvas.clientWidth / 2 + (x - camera.x) * camera.scale, siteCanvas.clientHeight / 2 - (y - camera.y) * camera.scale]; }
function toWorld(px, py) { return [camera.x + (px - siteCanvas.clientWidth / 2) / camera.scale, camera.y - (py - siteCanvas.clientHeight / 2) / camera.scale]; }

function fit(site) {
  const xs = [], ys = [];
  for (const s of site.sensors) { xs.push(s.x - 25, s.x + 25); ys.push(s.y - 25, s.y + 25); }
  for (const t of site.tracks) { xs.push(t.x); ys.push(t.y); }
  for (const h of site.headsets) if (h.placed) { xs.push(h.x); ys.push(h.y); }
  if (!xs.length) return;
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  camera.x = (x0 + x1) / 2; camera.y = (y0 + y1) / 2;
  camera.scale = Math.max(0.5, Math.min(siteCanvas.clientWidth / (x1 - x0 + 4), siteCanvas.clientHeight / (y1 - y0 + 4)));
  state.fitted = true;
}

function heightColour(z) {
  const t = Math.min(1, Math.max(0, (z + 0.3) / 3.0)); // ground blue, 3 m red
  return `hsl(${240 - 240 * t},85%,55%)`;
}

function drawSite() {
  const [ctx, w, h] = sized(siteCanvas);
  ctx.fillStyle = "#12161c"; ctx.fillRect(0, 0, w, h);
  const site = state.site;
  if (!site) return;
  if (!state.fitted) fit(site);
  // grid, 10 m
  ctx.strokeStyle = "#1d242d"; ctx.lineWidth = 1;
  const [wx0, wy1] = toWorld(0, 0), [wx1, wy0] = toWorld(w, h);
  for (let x = Math.ceil(wx0 / 10) * 10; x < wx1; x += 10) { const [px] = toScreen(x, 0); ctx.beginPath(); ctx.moveTo(px, 0); ctx.lineTo(px, h); ctx.stroke(); }
  for (let y = Math.ceil(wy0 / 10) * 10; y < wy1; y += 10) { const [, py] = toScreen(0, y); ctx.beginPath(); ctx.moveTo(0, py); ctx.lineTo(w, py); ctx.stroke(); }
  // points, coloured by height
  let points = 0;
  for (const cloud of Object.values(state.clouds)) {
    const p = cloud.points;
    const size = Math.max(1.2, Math.min(3, camera.scale * 0.05));
    for (let k = 0; k + 2 < p.length; k += 3) {
      const [sx, sy] = toScreen(p[k], p[k + 1]);
      if (sx < 0 || sy < 0 || sx > w || sy > h) continue;
      ctx.fillStyle = heightColour(p[k + 2]);
      ctx.fillRect(sx - size / 2, sy - size / 2, size, size);
      points++;
    }
  }
  // sensors and their range rings
  for (const s of site.sensors) {
    const [sx, sy] = toScreen(s.x, s.y);
    ctx.strokeStyle = "rgba(120,140,170,0.35)"; ctx.fillStyle = "rgba(120,140,170,0.8)"; ctx.font = "11px system-ui";
    for (let r = 10; r <= s.range_m; r += r < 50 ? 10 : 50) {
      ctx.beginPath(); ctx.arc(sx, sy, r * camera.scale, 0, 2 * Math.PI); ctx.stroke();
      ctx.fillText(`${r} m`, sx + r * camera.scale * 0.707 + 2, sy - r * camera.scale * 0.707 - 2);
    }
    ctx.fillStyle = "#e0e6ee"; ctx.fillRect(sx - 5, sy - 5, 10, 10);
    ctx.fillText(`${s.id} (${s.model})`, sx + 8, sy + 14);
  }
  // the site's paths (learned from its tracks, or given): centre-lines in their group's colour, as wide
  // as their spread, with the direction of travel and how many tracks took them
  let paths = 0;
  for (const path of site.paths || []) {
    const p = path.points;
    if (p.length < 4) continue;
    const rgb = CLASS_COLOURS[PATH_CLASSES[path.group]] || CLASS_COLOURS.unknown;
    ctx.strokeStyle = rgba(rgb, 0.14); ctx.lineWidth = Math.max(2, 2 * path.width_m * camera.scale);
    ctx.lineCap = "round"; ctx.lineJoin = "round";
    ctx.beginPath();
    for (let k = 0; k + 1 < p.length; k += 2) { const [sx, sy] = toScreen(p[k], p[k + 1]); if (k === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy); }
    ctx.stroke();
    ctx.strokeStyle = rgba(rgb, 0.45); ctx.lineWidth = 1; ctx.setLineDash([4, 4]); ctx.stroke(); ctx.setLineDash([]);
    const n = p.length;
    const [ex, ey] = toScreen(p[n - 2], p[n - 1]), [bx, by] = toScreen(p[n - 4], p[n - 3]);
    arrowLine(ctx, bx, by, ex, ey, rgba(rgb, 0.6));
    ctx.fillStyle = rgba(rgb, 0.7); ctx.font = "10px system-ui";
    const [lx, ly] = toScreen(p[0], p[1]);
    ctx.fillText(`${path.group} path ${path.id} (${path.source === "learned" ? path.tracks + " tracks" : "site file"})`, lx + 4, ly - 4);
    paths++;
  }
  // tracks: oriented boxes, velocity arrows, labels; coasting ones faded
  let boxes = 0, confirmed = 0;
  for (const t of site.tracks) {
    const rgb = CLASS_COLOURS[t.class] || CLASS_COLOURS.unknown;
    const alpha = t.state === "confirmed" ? 0.6 : 0.2;
    const [cx, cy] = toScreen(t.x, t.y);
    ctx.save(); ctx.translate(cx, cy); ctx.rotate(-t.yaw);
    const l = Math.max(2, t.length * camera.scale), wd = Math.max(2, t.width * camera.scale);
    ctx.fillStyle = rgba(rgb, alpha); ctx.strokeStyle = rgba(rgb, Math.min(1, alpha + 0.35)); ctx.lineWidth = 1.5;
    ctx.fillRect(-l / 2, -wd / 2, l, wd); ctx.strokeRect(-l / 2, -wd / 2, l, wd);
    ctx.restore();
    if (t.speed > 0.2) arrowLine(ctx, cx, cy, cx + t.vx * camera.scale, cy - t.vy * camera.scale, rgba(rgb, Math.min(1, alpha + 0.4)));
    ctx.fillStyle = rgba([235, 240, 245], 0.5 + alpha / 2); ctx.font = "11px system-ui";
    ctx.fillText(`#${t.id} ${t.class} ${fmt(t.speed)} m/s${t.state === "confirmed" ? "" : " (" + t.state + ")"}`, cx + 6, cy - 8);
    boxes++; if (t.state === "confirmed") confirmed++;
  }
  // headsets: view cone in the calibration state's colour, active hazards as lines with TTC
  let placed = 0;
  for (const hs of site.headsets) {
    if (!hs.placed) continue;
    placed++;
    const [hx, hy] = toScreen(hs.x, hs.y);
    const colour = STATE_COLOURS[hs.calibration] || STATE_COLOURS.uncalibrated;
    const half = (Math.min(hs.fov_deg, 359) * Math.PI) / 360;
    ctx.beginPath(); ctx.moveTo(hx, hy);
    ctx.arc(hx, hy, CONE_RANGE_M * camera.scale, -hs.yaw - half, -hs.yaw + half);
    ctx.closePath(); ctx.fillStyle = colour + "33"; ctx.fill(); ctx.strokeStyle = colour; ctx.lineWidth = 1.5; ctx.stroke();
    ctx.beginPath(); ctx.arc(hx, hy, 5, 0, 2 * Math.PI); ctx.fillStyle = colour; ctx.fill();
    ctx.font = "12px system-ui"; ctx.fillText(`${hs.id} ${hs.calibration}`, hx + 8, hy + 16);
    for (const hz of hs.hazards) {
      const [tx, ty] = toScreen(hz.x, hz.y);
      ctx.strokeStyle = RISK_COLOURS[hz.risk]; ctx.lineWidth = 2; ctx.setLineDash([6, 4]);
      ctx.beginPath(); ctx.moveTo(hx, hy); ctx.lineTo(tx, ty); ctx.stroke(); ctx.setLineDash([]);
      ctx.fillStyle = RISK_COLOURS[hz.risk]; ctx.font = "11px system-ui";
      ctx.fillText(`${hz.risk} ${hz.ttc_s === null ? "no TTC" : "TTC " + fmt(hz.ttc_s) + " s"} (${hz.cue})`, (hx + tx) / 2 + 4, (hy + ty) / 2 - 4);
    }
  }
  Object.assign(siteCanvas.dataset, { boxes, confirmed, headsets: site.headsets.length, cones: placed, points, paths, tracksStamp: site.tracks_stamp_s ?? "" });
  remember(state.drawnSite, site.tracks_stamp_s, { stamp: site.tracks_stamp_s, boxes, confirmed, cones: placed });
}

function arrowLine(ctx, x0, y0, x1, y1, colour) {
  const a = Math.atan2(y1 - y0, x1 - x0);
  ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
  ctx.beginPath(); ctx.moveTo(x1, y1);
  ctx.lineTo(x1 - 8 * Math.cos(a - 0.4), y1 - 8 * Math.sin(a - 0.4));
  ctx.lineTo(x1 - 8 * Math.cos(a + 0.4), y1 - 8 * Math.sin(a + 0.4));
  ctx.closePath(); ctx.fill();
}

function drawPanel() {
  const list = document.getElementById("services");
  list.replaceChildren();
  for (const s of state.site.services) {
    const li = el("li");
    const flag = s.alive ? (s.healthy ? "alive" : "STUCK") : "GONE";
    li.appendChild(el("b", `${s.service}/${s.instance} `));
    li.appendChild(el("span", flag, s.alive && s.healthy ? "ok" : "bad"));
    const rejected = Object.entries(s.rejected_by || {}).map(([k, v]) => `${k} ${v}`).join(", ");
    if (s.rejected) li.appendChild(el("span", ` · rejected ${s.rejected} (${rejected})`, "warn"));
    const rates = Object.entries(s.rates).slice(0, 3).map(([k, v]) => `${k} ${fmt(v)}/s`).join(" · ");
    if (rates) li.appendChild(el("div", rates, "muted small"));
    const timings = Object.entries(s.timings).slice(0, 3).map(([k, v]) => `${k} p50 ${fmt(v.p50, 2)} / p90 ${fmt(v.p90, 2)} ms`).join(" · ");
    if (timings) li.appendChild(el("div", timings, "muted small"));
    list.appendChild(li);
  }
  const headsetList = document.getElementById("headsets");
  headsetList.replaceChildren();
  for (const hs of state.site.headsets) {
    const li = el("li");
    li.appendChild(el("span", `${hs.id} `));
    li.appendChild(el("span", hs.calibration, hs.calibration === "calibrated" ? "ok" : "warn"));
    const unc = hs.uncertainty_m === null ? "" : ` ±${fmt(hs.uncertainty_m)} m`;
    li.appendChild(el("span", `${unc} · ${hs.hazards.length} active hazard(s)${hs.placed ? "" : " · not placed (uncalibrated)"}`, "muted"));
    headsetList.appendChild(li);
  }
}

// ---- the wearer's view --------------------------------------------------------------------------

function drawWearer() {
  const [ctx, w, h] = sized(wearerCanvas);
  const sky = ctx.createLinearGradient(0, 0, 0, h);
  sky.addColorStop(0, "#1a2433"); sky.addColorStop(1, "#0f1217");
  ctx.fillStyle = sky; ctx.fillRect(0, 0, w, h);
  const view = state.wearer;
  ctx.font = "14px system-ui"; ctx.fillStyle = "#d8dee6";
  if (!view) { ctx.fillText(state.wearerId ? `waiting for ${state.wearerId}…` : "pick a headset", 16, 24); return; }
  const half = w / 2;
  const screen = (uv) => [half + uv[0] * half, h / 2 - uv[1] * half];
  // the floor, world-locked: polylines broken where a point is behind the eye
  ctx.strokeStyle = "rgba(110,130,160,0.28)"; ctx.lineWidth = 1;
  for (const line of view.floor || []) {
    let open = false;
    ctx.beginPath();
    for (const uv of line) {
      if (!uv || Math.abs(uv[0]) > 6 || Math.abs(uv[1]) > 6) { open = false; continue; }
      const [x, y] = screen(uv);
      if (open) ctx.lineTo(x, y); else ctx.moveTo(x, y);
      open = true;
    }
    ctx.stroke();
  }
  let boxes = 0, arrows = 0;
  const arrowSlots = {};
  for (const item of view.items) {
    const colour = RISK_COLOURS[item.risk];
    if (item.cue === "box") {
      boxes++;
      if (!item.corners) continue;
      ctx.strokeStyle = colour; ctx.lineWidth = 2;
      for (const [a, b] of EDGES) {
        const ca = item.corners[a], cb = item.corners[b];
        if (!ca || !cb) continue;
        const [x0, y0] = screen(ca), [x1, y1] = screen(cb);
        ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
      }
      if (item.label) {
        const [lx, ly] = screen(item.label);
        ctx.fillStyle = colour; ctx.font = "13px system-ui"; ctx.textAlign = "center";
        ctx.fillText(`${item.class} #${item.id} · ${fmt(item.distance_m)} m${item.ttc_s === null ? "" : " · TTC " + fmt(item.ttc_s) + " s"}`, lx, ly - 6);
        ctx.textAlign = "left";
      }
    } else if (item.cue === "arrow") {
      arrows++;
      const slot = `${item.side}/${item.vertical}`;
      const k = (arrowSlots[slot] = (arrowSlots[slot] || 0) + 1) - 1;
      const right = item.side === "right";
      const x = right ? w - 46 : 46;
      const y = (item.vertical === "up" ? h * 0.38 : h * 0.62) + k * 56 * (item.vertical === "up" ? -1 : 1);
      const dir = right ? 1 : -1;
      ctx.fillStyle = colour;
      ctx.beginPath(); ctx.moveTo(x + dir * 30, y); ctx.lineTo(x - dir * 10, y - 22); ctx.lineTo(x - dir * 10, y + 22); ctx.closePath(); ctx.fill();
      ctx.font = "12px system-ui"; ctx.textAlign = right ? "right" : "left";
      ctx.fillText(`${item.class} ${fmt(item.distance_m)} m${item.ttc_s === null ? "" : " · TTC " + fmt(item.ttc_s) + " s"}`, x - dir * 16, y + 38);
      ctx.textAlign = "left";
    }
  }
  ctx.fillStyle = "#d8dee6"; ctx.font = "13px system-ui";
  const status = view.stale ? "no LiDAR data" : `seq ${view.seq ?? "–"} · data ${fmt((view.data_age_s ?? 0) * 1000, 0)} ms old`;
  ctx.fillText(`${view.headset} · ${view.calibration ?? "not connected"} · FoV ${fmt(view.fov_deg, 0)}° · ${status}`, 16, 22);
  if (view.stale) { ctx.fillStyle = "#ff9d2e"; ctx.font = "bold 22px system-ui"; ctx.textAlign = "center"; ctx.fillText("no LiDAR data", half, h / 2); ctx.textAlign = "left"; }
  Object.assign(wearerCanvas.dataset, { seq: view.seq ?? "", boxes, arrows, headset: view.headset });
  remember(state.drawnWearer, view.seq, { seq: view.seq, headset: view.headset, boxes, arrows });
}

function drawWearerPanel() {
  const view = state.wearer;
  if (!view) return;
  document.getElementById("wearer-title").textContent = `Wearer ${view.headset}`;
  const bits = [view.connected ? "watching" : `not connected${view.error ? " (" + view.error + ")" : ""}`, view.calibration ?? "no calibration yet"];
  document.getElementById("wearer-status").textContent = bits.join(" · ");
  const list = document.getElementById("wearer-items");
  list.replaceChildren();
  for (const item of view.items) {
    const li = el("li");
    li.appendChild(el("span", `${item.cue === "arrow" ? "arrow " + item.side + "/" + item.vertical : item.cue} `));
    li.appendChild(el("span", item.risk, `risk-${item.risk}`));
    li.appendChild(el("span", ` ${item.class} #${item.id} ${fmt(item.distance_m)} m at ${fmt(item.bearing_deg, 0)}°${item.ttc_s === null ? "" : " · TTC " + fmt(item.ttc_s) + " s"}`, "muted"));
    list.appendChild(li);
  }
}

function draw() {
  if (state.view === "site") drawSite(); else drawWearer();
}

window.addEventListener("hashchange", () => { readHash(); state.wearer = null; show(state.view); });
readHash();
show(state.view);
connect();
