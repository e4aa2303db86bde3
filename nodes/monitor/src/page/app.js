// eyegate monitor page: the live feed over a WebSocket, drawn on canvases; the review of a
// recording through the monitor's /api/review. The page never shows a verdict it has not
// received within STALE_MS: silence is NO DATA, never the last "enabled".
"use strict";

const STALE_MS = 500;
// How often the page acknowledges what it has handled (flow.rs holds back what a slow page
// cannot take).
const ACK_EVERY_MS = 50;
const PLOT_S = 10;
const KEEP_NS = (PLOT_S + 2) * 1e9;

const REASONS = {
  not_armed: "Not armed",
  no_reference: "No reference position yet",
  tumour_displacement: "Tumour displaced beyond tolerance",
  rotation: "Eye rotated beyond tolerance",
  blink: "Blink",
  saccade: "Saccade",
  lid_occlusion: "Eyelid covers the pupil",
  blur: "Motion blur",
  low_confidence: "Low confidence in the pose",
  degenerate_geometry: "Degenerate geometry",
  stale_gaze: "Gaze results late",
  stale_motion: "Motion check late",
  node_lost: "A required node was lost",
  frames_dropped: "Frames dropped",
  calibration_mismatch: "Calibration mismatch",
  plan_mismatch: "Plan mismatch",
  clock_skew: "Clock skew between hosts",
  settling: "Settling after a change",
  latched_fault: "Latched fault: an operator reset is needed",
  no_gaze: "No gaze solution",
  camera_fault: "Camera fault",
  bad_input: "Bad or forged input",
  node_failed: "A required node failed",
  other_reference: "A sample of another reference epoch",
  uncalibrated_optics: "Eye optics not calibrated",
};

const $ = (id) => document.getElementById(id);

const live = {
  socket: null,
  open: false,
  hello: null,
  gate: null,
  gateAt: -Infinity,
  gateCount: 0,
  latestNs: 0,
  gaze: [],
  pose: null,
  motion: { left: [], right: [] },
  previews: { left: null, right: null },
  health: new Map(),
  alive: new Map(),
  cameras: new Map(),
  received: 0,
  acked: 0,
  ackedAt: -Infinity,
};

// ---------------------------------------------------------------- the feed

function connect() {
  const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/feed";
  const socket = new WebSocket(url);
  live.socket = socket;
  live.received = 0;
  live.acked = 0;
  socket.onopen = () => { live.open = true; };
  socket.onclose = () => {
    live.open = false;
    if (live.socket === socket) {
      showGate();
      setTimeout(connect, 1000);
    }
  };
  socket.onmessage = (message) => {
    live.received += 1;
    let update;
    try { update = JSON.parse(message.data); } catch (e) { return; }
    handle(update);
    if (performance.now() - live.ackedAt > ACK_EVERY_MS) ack();
  };
}

// What this page has handled: the monitor holds back live updates while too much is on
// the way (flow.rs), so a page slower than the feed skips, never falls seconds behind.
function ack() {
  const socket = live.socket;
  if (!socket || socket.readyState !== WebSocket.OPEN || live.acked === live.received) return;
  socket.send(JSON.stringify({ t: "ack", n: live.received }));
  live.acked = live.received;
  live.ackedAt = performance.now();
}

function handle(u) {
  switch (u.t) {
    case "hello": return onHello(u);
    case "gate": return onGate(u);
    case "gaze": return onGaze(u);
    case "motion": return onMotion(u);
    case "preview": return onPreview(u);
    case "health": live.health.set(u.health.node, { ...u.health, at: performance.now() }); return;
    case "alive": live.alive.set(u.node, u.alive); return showGate();
    case "camera": live.cameras.set(u.camera.camera, u.camera); return;
    case "event": return addEvent(u.event);
  }
}

function onHello(h) {
  live.hello = h;
  $("room").textContent = "room " + h.room;
  $("calibration-id").textContent = h.files.calibration_id || "–";
  $("plan-id").textContent = h.files.plan_id || "–";
  for (const health of h.snapshot.health) live.health.set(health.node, { ...health, at: performance.now() });
  for (const [node, alive] of Object.entries(h.snapshot.alive)) live.alive.set(node, alive);
  for (const camera of h.snapshot.cameras) live.cameras.set(camera.camera, camera);
  $("events").replaceChildren();
  for (const event of h.snapshot.events) addEvent(event);
  renderOperator(h);
  renderSession(h);
  drawGeometry();
}

function onGate(g) {
  live.gate = g;
  // As of when the arbiter made it (its age on reaching the monitor): a backlog flushed
  // after a cut must not hold off NO DATA.
  live.gateAt = performance.now() - Math.min(Math.max(g.age_ms || 0, 0), STALE_MS);
  live.gateCount += 1;
  // When the arbiter made it (realtime ms): how late the control room sees its verdicts.
  $("gate").dataset.producedMs = String(g.produced_ns / 1e6);
  $("calibration-id").textContent = g.calibration_id;
  $("plan-id").textContent = g.plan_id;
  showGate();
}

function onGaze(g) {
  live.latestNs = Math.max(live.latestNs, g.capture_ns);
  if (g.pose) live.pose = g;
  live.gaze.push(g);
  while (live.gaze.length && live.gaze[0].capture_ns < live.latestNs - KEEP_NS) live.gaze.shift();
}

function onMotion(m) {
  live.latestNs = Math.max(live.latestNs, m.capture_ns);
  const list = live.motion[m.camera];
  if (!list) return;
  list.push(m);
  while (list.length && list[0].capture_ns < live.latestNs - KEEP_NS) list.shift();
}

function onPreview(p) {
  const image = new Image();
  image.onload = () => {
    live.previews[p.camera] = { preview: p, image };
    const canvas = $("camera-" + p.camera);
    drawCamera(canvas, image, p, p.features);
    canvas.dataset.frame = String(p.frame_id);
    canvas.dataset.captureMs = String(p.capture_ns / 1e6);
    canvas.dataset.drawn = String(Number(canvas.dataset.drawn) + 1);
    const f = p.features;
    $("camera-" + p.camera + "-info").textContent = `frame ${p.frame_id}` +
      (f && f.pupil ? ` · pupil ${f.pupil.centre_px.map((v) => v.toFixed(1)).join(", ")} px` : f ? ` · ${f.pupil_missing}` : "") +
      (f && f.glints ? ` · ${f.glints.length} glint(s)` : "") +
      (f && f.torsion_deg != null ? ` · torsion ${f.torsion_deg.toFixed(2)}°` : "");
  };
  if (p.image) image.src = p.image;
}

// ---------------------------------------------------------------- the gate

function words(reasons) {
  return reasons.map((r) => REASONS[r] || r);
}

function showGate() {
  const box = $("gate");
  const age = performance.now() - live.gateAt;
  let state, title, why, reasons = [];
  if (!live.open) {
    state = "nodata"; title = "NO DATA"; why = "the connection to the monitor is lost";
  } else if (live.gate && live.alive.get(live.gate.from) === false) {
    // Its link closed (a stop or a crash): no need to wait out STALE_MS. A hung arbiter
    // keeps its token; STALE_MS catches that.
    state = "nodata"; title = "NO DATA"; why = `the arbiter (${live.gate.from}) has left the room`;
  } else if (!live.gate || age > STALE_MS) {
    state = "nodata"; title = "NO DATA";
    why = live.gate ? `no verdict from the arbiter for ${(age / 1000).toFixed(1)} s` : "no verdict from the arbiter yet";
  } else if (live.gate.state === "Enable" && live.gate.enabled_now) {
    state = "enable"; title = "BEAM ENABLED"; why = "every check passes";
  } else {
    state = "inhibit"; title = "BEAM INHIBITED";
    reasons = live.gate.state === "Enable" ? ["the ENABLE had expired when it arrived"] : words(live.gate.reasons);
    why = "";
  }
  box.dataset.state = state;
  box.dataset.seq = live.gate && state !== "nodata" ? String(live.gate.seq) : "";
  box.dataset.count = String(live.gateCount);
  $("gate-state").textContent = title;
  $("gate-why").textContent = why;
  const list = $("gate-reasons");
  list.replaceChildren(...reasons.map((r) => { const li = document.createElement("li"); li.textContent = r; return li; }));
  $("gate-mode").textContent = live.gate && state !== "nodata" ? `arbiter ${live.gate.mode} · verdict ${live.gate.seq}` : "";
}

// ---------------------------------------------------------------- cameras

function drawCamera(canvas, image, p, features) {
  const ctx = canvas.getContext("2d");
  ctx.drawImage(image, 0, 0, canvas.width, canvas.height);
  if (!features) return;
  // Sensor pixels -> canvas pixels.
  const k = canvas.width / (p.width_px * p.scale);
  const x = (v) => (v - p.offset_px[0]) * k;
  const y = (v) => (v - p.offset_px[1]) * k;
  ctx.lineWidth = 2;
  if (features.pupil) {
    const [cx, cy] = features.pupil.centre_px;
    const [a, b] = features.pupil.semi_axes_px;
    const angle = features.pupil.angle_deg * Math.PI / 180;
    ctx.strokeStyle = "#00e676";
    ctx.beginPath();
    ctx.ellipse(x(cx), y(cy), a * k, b * k, angle, 0, 2 * Math.PI);
    ctx.stroke();
    // The iris band the torsion is measured on (the detector's rings), and the torsion.
    const inner = a + 4, outer = a + Math.min(0.9 * a, 60);
    ctx.strokeStyle = "#40c4ff";
    ctx.setLineDash([6, 5]);
    for (const r of [inner, outer]) {
      ctx.beginPath();
      ctx.ellipse(x(cx), y(cy), r * k, (r * b / a) * k, angle, 0, 2 * Math.PI);
      ctx.stroke();
    }
    ctx.setLineDash([]);
    if (features.torsion_deg != null) {
      const t = -Math.PI / 2 + features.torsion_deg * Math.PI / 180;
      ctx.beginPath();
      ctx.moveTo(x(cx) + Math.cos(t) * inner * k, y(cy) + Math.sin(t) * inner * k);
      ctx.lineTo(x(cx) + Math.cos(t) * (outer + 10) * k, y(cy) + Math.sin(t) * (outer + 10) * k);
      ctx.stroke();
    }
  }
  ctx.strokeStyle = "#ffea00";
  ctx.fillStyle = "#ffea00";
  ctx.font = "12px sans-serif";
  for (const g of features.glints || []) {
    const gx = x(g.centre_px[0]), gy = y(g.centre_px[1]);
    ctx.beginPath();
    ctx.moveTo(gx - 7, gy); ctx.lineTo(gx + 7, gy);
    ctx.moveTo(gx, gy - 7); ctx.lineTo(gx, gy + 7);
    ctx.stroke();
    // Two glints sit close together: their labels go on opposite sides.
    if (g.led % 2) ctx.fillText("LED " + g.led, gx + 8, gy - 6); else ctx.fillText("LED " + g.led, gx - 48, gy + 16);
  }
}

// ---------------------------------------------------------------- plots

// Runs of blink and saccade from one camera's motion verdicts: [kind, from_ns, to_ns].
function spans(motions, endNs) {
  const out = [];
  for (const kind of ["blink", "saccade"]) {
    let from = null;
    for (const m of motions) {
      const on = m.flags.includes(kind);
      if (on && from === null) from = m.capture_ns;
      if (!on && from !== null) { out.push([kind, from, m.capture_ns]); from = null; }
    }
    if (from !== null) out.push([kind, from, endNs]);
  }
  return out;
}

function drawPlot(canvas, samples, value, tolerance, unit, endNs, runs) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, left = 50, bottom = 22;
  ctx.fillStyle = "#0d1014";
  ctx.fillRect(0, 0, w, h);
  const startNs = endNs - PLOT_S * 1e9;
  const tx = (ns) => left + (ns - startNs) / (PLOT_S * 1e9) * (w - left - 8);
  const values = samples.map(value).filter((v) => v != null);
  const top = Math.max(tolerance ? tolerance * 2 : 1, ...values) * 1.1;
  const ty = (v) => (h - bottom) - v / top * (h - bottom - 8);
  for (const [kind, from, to] of runs) {
    ctx.fillStyle = kind === "blink" ? "#7c4dff55" : "#ff910055";
    const a = Math.max(tx(from), left), b = Math.min(tx(to), w - 8);
    if (b > a) ctx.fillRect(a, 0, b - a, h - bottom);
  }
  if (tolerance) {
    ctx.fillStyle = "#1f9d4c30";
    ctx.fillRect(left, ty(tolerance), w - left - 8, ty(0) - ty(tolerance));
    ctx.strokeStyle = "#ff5252";
    ctx.setLineDash([8, 4]);
    ctx.beginPath(); ctx.moveTo(left, ty(tolerance)); ctx.lineTo(w - 8, ty(tolerance)); ctx.stroke();
    ctx.setLineDash([]);
  }
  ctx.fillStyle = "#8a96a3";
  ctx.font = "12px sans-serif";
  for (const v of [0, top / 2, top]) ctx.fillText(v.toFixed(2), 4, ty(v) + 4);
  for (let s = 0; s <= PLOT_S; s += 2) ctx.fillText(`-${PLOT_S - s} s`, tx(startNs + s * 1e9) - 12, h - 6);
  if (tolerance) ctx.fillText(`tolerance ${tolerance} ${unit}`, w - 140, ty(tolerance) - 4);
  ctx.fillText("blink", w - 200, 14); ctx.fillStyle = "#7c4dff"; ctx.fillRect(w - 215, 5, 10, 10);
  ctx.fillStyle = "#8a96a3"; ctx.fillText("saccade", w - 130, 14); ctx.fillStyle = "#ff9100"; ctx.fillRect(w - 145, 5, 10, 10);
  ctx.strokeStyle = "#e8ecf0";
  ctx.lineWidth = 2;
  ctx.beginPath();
  let drawing = false, count = 0;
  for (const s of samples) {
    if (s.capture_ns >= startNs) count += 1;
    const v = value(s);
    if (v == null || s.capture_ns < startNs) { drawing = false; continue; }
    if (drawing) ctx.lineTo(tx(s.capture_ns), ty(v)); else ctx.moveTo(tx(s.capture_ns), ty(v));
    drawing = true;
  }
  ctx.stroke();
  ctx.lineWidth = 1;
  canvas.dataset.samples = String(count);
  canvas.dataset.end = String(endNs);
}

const displacement = (g) => (g.pose ? g.pose.displacement_mm : null);
const rotation = (g) => (g.pose ? g.pose.rotation_deg : null);

function drawPlots(prefix, gaze, motions, endNs) {
  const plan = live.hello && live.hello.files.plan;
  const runs = [...spans(motions.left, endNs), ...spans(motions.right, endNs)];
  drawPlot($(prefix + "plot-displacement"), gaze, displacement, plan && plan.tolerance_mm, "mm", endNs, runs);
  drawPlot($(prefix + "plot-rotation"), gaze, rotation, plan && plan.tolerance_deg, "°", endNs, runs);
}

// ---------------------------------------------------------------- geometry

function drawGeometry() {
  const geometry = live.hello && live.hello.files.geometry;
  const pose = live.pose && live.pose.pose;
  drawView($("geometry-top"), geometry, pose, 0, 2);
  drawView($("geometry-side"), geometry, pose, 2, 1);
  $("pose").textContent = pose ? [
    `tumour      ${pose.tumour_mm.map((v) => v.toFixed(2)).join("  ")} mm`,
    `cornea      ${pose.cornea_centre_mm.map((v) => v.toFixed(2)).join("  ")} mm`,
    `optic axis  ${pose.optic_axis.map((v) => v.toFixed(3)).join("  ")}`,
    `torsion     ${pose.torsion_deg.toFixed(2)}°`,
    `displaced   ${pose.displacement_mm == null ? "– (no reference)" : pose.displacement_mm.toFixed(3) + " mm"}`,
    `rotated     ${pose.rotation_deg == null ? "–" : pose.rotation_deg.toFixed(2) + "°"}`,
    `source      ${live.pose.source}, confidence ${live.pose.confidence.toFixed(2)}`,
  ].join("\n") : "no pose yet";
}

// One projection of the rig: world axes `a` (to the right) and `b` (downwards).
function drawView(canvas, geometry, pose, a, b) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height;
  ctx.fillStyle = "#0d1014";
  ctx.fillRect(0, 0, w, h);
  if (!geometry) {
    ctx.fillStyle = "#8a96a3";
    ctx.fillText("no calibration from the room", 12, 20);
    return;
  }
  const points = [...geometry.cameras.map((c) => c.position_mm), ...geometry.leds.map((l) => l.position_mm)];
  if (pose) points.push(pose.rotation_centre_mm, pose.tumour_mm, pose.cornea_centre_mm);
  const lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
  for (const p of points) {
    lo[0] = Math.min(lo[0], p[a]); hi[0] = Math.max(hi[0], p[a]);
    lo[1] = Math.min(lo[1], p[b]); hi[1] = Math.max(hi[1], p[b]);
  }
  const margin = 30;
  const scale = Math.min((w - 2 * margin) / Math.max(hi[0] - lo[0], 40), (h - 2 * margin) / Math.max(hi[1] - lo[1], 40));
  const cx = (lo[0] + hi[0]) / 2, cy = (lo[1] + hi[1]) / 2;
  const px = (p) => [w / 2 + (p[a] - cx) * scale, h / 2 + (p[b] - cy) * scale];
  ctx.font = "12px sans-serif";
  for (const c of geometry.cameras) {
    const [x, y] = px(c.position_mm);
    const tip = px(c.position_mm.map((v, i) => v + c.axis[i] * 60));
    ctx.strokeStyle = "#90a4ae";
    ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(tip[0], tip[1]); ctx.stroke();
    ctx.fillStyle = "#cfd8dc";
    ctx.fillRect(x - 6, y - 6, 12, 12);
    ctx.fillText(c.name, x + 8, y - 8);
  }
  for (const l of geometry.leds) {
    const [x, y] = px(l.position_mm);
    ctx.fillStyle = "#ffea00";
    ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI); ctx.fill();
    ctx.fillText(l.name, x + 6, y + 12);
  }
  if (!pose) return;
  const [ex, ey] = px(pose.rotation_centre_mm);
  ctx.strokeStyle = "#e8ecf0";
  ctx.beginPath(); ctx.arc(ex, ey, 12 * scale, 0, 2 * Math.PI); ctx.stroke();
  const [kx, ky] = px(pose.cornea_centre_mm);
  ctx.fillStyle = "#40c4ff";
  ctx.beginPath(); ctx.arc(kx, ky, 3, 0, 2 * Math.PI); ctx.fill();
  const far = px(pose.cornea_centre_mm.map((v, i) => v + pose.optic_axis[i] * 40));
  ctx.strokeStyle = "#40c4ff";
  ctx.beginPath(); ctx.moveTo(ex, ey); ctx.lineTo(far[0], far[1]); ctx.stroke();
  const [tx, ty] = px(pose.tumour_mm);
  ctx.fillStyle = "#ff5252";
  ctx.beginPath(); ctx.arc(tx, ty, 4, 0, 2 * Math.PI); ctx.fill();
  ctx.fillText("tumour", tx + 6, ty - 6);
  ctx.fillStyle = "#8a96a3";
  ctx.fillText("optic axis", far[0] + 4, far[1]);
}

// ---------------------------------------------------------------- health and events

function cell(text) { const td = document.createElement("td"); td.textContent = text; return td; }

function drawHealth() {
  const rows = [];
  const nodes = new Set([...live.alive.keys(), ...live.health.keys()]);
  for (const node of [...nodes].sort()) {
    const h = live.health.get(node);
    const alive = live.alive.get(node);
    const tr = document.createElement("tr");
    if (alive === false) tr.className = "lost";
    else if (h && h.state !== "Ok") tr.className = "degraded";
    tr.append(
      cell(node),
      cell(alive === undefined ? "?" : alive ? "yes" : "LOST"),
      cell(h ? h.state : "–"),
      cell(h ? `${h.rate_hz.toFixed(0)} /s` : "–"),
      cell(h ? `${h.latency_p50_ms.toFixed(2)} ms` : "–"),
      cell(h ? `${h.latency_max_ms.toFixed(2)} ms` : "–"),
      cell(h ? String(h.skipped_frames) : "–"),
      cell(h ? h.detail : ""),
      cell(h ? `${((performance.now() - h.at) / 1000).toFixed(1)} s` : "–"),
    );
    rows.push(tr);
  }
  for (const [name, c] of live.cameras) {
    const info = $("camera-" + name + "-state");
    if (!info) continue;
    info.textContent = `${c.status} · ${c.backend} · ${c.measured_fps.toFixed(0)} fps` +
      (c.incomplete_frames || c.lost_frames ? ` · ${c.incomplete_frames} incomplete, ${c.lost_frames} lost` : "") +
      (c.reconnects ? ` · ${c.reconnects} reconnect(s)` : "") +
      (c.temperature_c != null ? ` · ${c.temperature_c.toFixed(1)} °C` : "") +
      (c.strobe ? ` · LED ${c.strobe}` : "");
    info.dataset.status = c.status;
  }
  $("health").replaceChildren(...rows);
}

function clock(ns) {
  const d = new Date(ns / 1e6);
  return d.toISOString().slice(11, 23);
}

function addEvent(e) {
  const li = document.createElement("li");
  li.className = e.kind;
  li.textContent = `${clock(e.produced_ns)}  ${e.node}  ${e.text}`;
  const list = $("events");
  list.prepend(li);
  while (list.children.length > 200) list.lastChild.remove();
}

// ---------------------------------------------------------------- the operator

async function post(path, body) {
  const response = await fetch(path, {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(body || {}),
  });
  let answer = {};
  try { answer = await response.json(); } catch (e) { /* not JSON */ }
  return { ok: response.ok && answer.ok !== false, ...answer };
}

// Controls exist in the page only for a signed-in operator: a read-only page has none.
function renderOperator(hello) {
  const box = $("operator");
  box.replaceChildren();
  if (!hello.sign_in) {
    box.textContent = "read-only monitor";
    return;
  }
  if (!hello.operator) {
    const name = Object.assign(document.createElement("input"), { id: "signin-name", placeholder: "operator name", autocomplete: "username" });
    const password = hello.sign_in_with === "password";
    const key = Object.assign(document.createElement("input"), { id: "signin-key", type: "password", placeholder: password ? "password" : "operator key", autocomplete: "current-password" });
    const button = Object.assign(document.createElement("button"), { id: "signin", type: "submit", textContent: "Sign in" });
    const note = Object.assign(document.createElement("span"), { id: "signin-note" });
    const form = Object.assign(document.createElement("form"), { id: "signin-form" });
    form.onsubmit = async (event) => {
      event.preventDefault();
      note.textContent = "";
      const answer = await post("/api/login", password ? { operator: name.value, password: key.value } : { operator: name.value, key: key.value });
      if (answer.ok) reconnect(); else note.textContent = answer.error || "refused";
    };
    form.append(name, key, button, note);
    box.append(form);
    return;
  }
  const controls = Object.assign(document.createElement("div"), { id: "operator-controls" });
  for (const [command, label] of [["arm", "Arm"], ["disarm", "Disarm"], ["set_reference", "Set reference"], ["reset_latch", "Reset latch"]]) {
    const b = Object.assign(document.createElement("button"), { type: "button", textContent: label });
    b.dataset.command = command;
    b.onclick = async () => {
      const answer = await post("/api/command", { command });
      if (!answer.ok) addEvent({ produced_ns: Date.now() * 1e6, node: "page", kind: "CommandRejected", text: answer.error || "not sent" });
    };
    controls.append(b);
  }
  const who = Object.assign(document.createElement("span"), { id: "signed-in", textContent: "operator " + hello.operator });
  const out = Object.assign(document.createElement("button"), { id: "signout", type: "button", textContent: "Sign out" });
  out.onclick = async () => { await post("/api/logout"); reconnect(); };
  box.append(controls, who, out);
}

function reconnect() {
  const old = live.socket;
  live.socket = null;
  if (old) old.close();
  connect();
}

// ---------------------------------------------------------------- the treatment session

// `eyegate session`'s steps run by the monitor for the signed-in operator: its lines as they
// come, its questions answered here, by the operator who started it.
const session = { timer: null, operator: null, lines: -1 };

function renderSession(hello) {
  session.operator = hello.operator || null;
  $("session").hidden = !session.operator;
  if (session.operator && !session.timer) session.timer = setInterval(pollSession, 500);
  if (!session.operator && session.timer) { clearInterval(session.timer); session.timer = null; }
  pollSession();
}

async function pollSession() {
  if ($("session").hidden) return;
  try {
    showSession(await (await fetch("/api/session")).json());
  } catch (e) { /* the next poll */ }
}

function showSession(status) {
  const run = status.run;
  const running = Boolean(run && run.running);
  const mine = Boolean(run && run.operator === session.operator);
  $("session-start").disabled = !status.available || running;
  $("session-stop").hidden = !running;
  $("session-note").textContent = status.available ? "" : status.why;
  let state = "none", text = "no session since the monitor started";
  if (run && running) { state = "running"; text = `running, started by operator ${run.operator}`; }
  else if (run) {
    state = run.exit === "0" ? "passed" : "failed";
    text = (run.exit === "0" ? "closed" : "stopped") + ` (exit ${run.exit})` +
      (run.stopped_by ? `, stopped from the page by operator ${run.stopped_by}` : "");
  }
  $("session").dataset.state = state;
  $("session-state").textContent = text;
  const asked = Boolean(run && run.question);
  $("session-question").hidden = !asked;
  $("session-question-text").textContent = asked ? run.question : "";
  for (const id of ["session-yes", "session-no"]) $(id).disabled = !asked || !mine;
  const lines = run ? run.lines : [];
  const box = $("session-lines");
  if (lines.length !== session.lines || (run && run.dropped)) {
    session.lines = lines.length;
    box.textContent = lines.join("\n");
    box.scrollTop = box.scrollHeight;
  }
}

async function sessionPost(path, body) {
  const answer = await post(path, body);
  $("session-note").textContent = answer.ok ? "" : answer.error || "refused";
  pollSession();
}

$("session-start").onclick = () => sessionPost("/api/session/start", {
  treatment_s: Number($("session-treatment-s").value),
  no_subject: $("session-no-subject").checked,
});
$("session-yes").onclick = () => sessionPost("/api/session/answer", { yes: true });
$("session-no").onclick = () => sessionPost("/api/session/answer", { yes: false });
$("session-stop").onclick = () => sessionPost("/api/session/stop");

// ---------------------------------------------------------------- review

const review = { status: null, timer: null, at: null };

async function listRecordings() {
  const answer = await (await fetch("/api/recordings")).json().catch(() => ({}));
  const select = $("recordings");
  select.replaceChildren();
  if (!answer.ok) { $("review-status").textContent = answer.error || "no recordings"; return; }
  for (const r of answer.recordings) {
    const where = r.at === "here" ? "" : ` · on ${r.at}`;
    select.append(Object.assign(document.createElement("option"), { value: r.name, textContent: `${r.name} (${r.mb.toFixed(0)} MB${where})` }));
  }
  const remote = answer.remote && answer.remote.error ? ` · the recorder: ${answer.remote.error}` : "";
  $("review-status").textContent = answer.recordings.length ? remote.slice(3) : `no recordings in ${answer.dir}${remote}`;
}

async function openRecording() {
  const name = $("recordings").value;
  if (!name) return;
  const answer = await post("/api/review/open", { name });
  if (!answer.ok) { $("review-status").textContent = answer.error; return; }
  pollReview();
}

async function pollReview() {
  const status = await (await fetch("/api/review/status")).json();
  review.status = status;
  if (status.state === "fetching") {
    $("review-status").textContent = `fetching ${status.name} from ${status.from}: ${(status.progress * 100).toFixed(0)} %`;
    setTimeout(pollReview, 300);
  } else if (status.state === "indexing") {
    $("review-status").textContent = `indexing ${status.name}: ${(status.progress * 100).toFixed(0)} %`;
    setTimeout(pollReview, 300);
  } else if (status.state === "failed") {
    $("review-status").textContent = `${status.name}: ${status.error}`;
  } else if (status.state === "ready") {
    const s = (status.end_ns - status.start_ns) / 1e9;
    $("review-status").textContent = `${status.name}: ${s.toFixed(1)} s` +
      (status.closed_cleanly ? "" : " · not closed cleanly") +
      (status.damage.length ? ` · ${status.damage.length} damaged part(s) skipped` : "");
    $("scrub").disabled = false;
    drawTimeline();
    scrubTo(status.start_ns + (status.end_ns - status.start_ns) / 2);
  }
}

function drawTimeline() {
  const s = review.status;
  const canvas = $("timeline");
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height;
  ctx.fillStyle = "#0d1014";
  ctx.fillRect(0, 0, w, h);
  const x = (ns) => (ns - s.start_ns) / Math.max(s.end_ns - s.start_ns, 1) * w;
  for (const [from, to, state] of s.segments) {
    ctx.fillStyle = state === "Enable" ? "#1f9d4c" : "#c62828";
    ctx.fillRect(x(from), 10, Math.max(x(to) - x(from), 1), h - 30);
  }
  ctx.fillStyle = "#80d8ff";
  for (const e of s.events) ctx.fillRect(x(e.log_ns), 0, 1, 10);
  if (review.at != null) {
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(x(review.at) - 1, 0, 3, h);
  }
  ctx.fillStyle = "#8a96a3";
  ctx.font = "13px sans-serif";
  ctx.fillText("beam enabled", 4, h - 5);
  ctx.fillText("events ▲ top · gate verdict below", 120, h - 5);
}

async function scrubTo(ns) {
  const s = review.status;
  if (!s || s.state !== "ready") return;
  review.at = Math.round(ns);
  $("scrub").value = String(Math.round((ns - s.start_ns) / Math.max(s.end_ns - s.start_ns, 1) * 1000));
  drawTimeline();
  const moment = await (await fetch(`/api/review/at?t=${review.at}`)).json();
  if (review.at !== moment.t) return;
  showMoment(moment);
}

function showMoment(m) {
  const s = review.status;
  $("review-time").textContent = `${clock(m.t)} UTC · ${((m.t - s.start_ns) / 1e9).toFixed(3)} s into ${s.name}`;
  const gate = m.gate;
  $("review-gate-state").textContent = gate ? `RECORDED: ${gate.state === "Enable" ? "BEAM ENABLED" : "BEAM INHIBITED"}` : "RECORDED: no verdict yet";
  $("review-gate-reasons").replaceChildren(...(gate ? words(gate.reasons) : []).map((r) => { const li = document.createElement("li"); li.textContent = r; return li; }));
  for (const c of m.cameras) {
    const canvas = $("review-camera-" + c.camera);
    if (!c.image || !c.image.image) continue;
    const image = new Image();
    image.onload = () => {
      drawCamera(canvas, image, c.image, c.features && c.features.frame_id >= c.image.frame_id - 2 ? c.features : null);
      canvas.dataset.drawn = String(Number(canvas.dataset.drawn || 0) + 1);
    };
    image.src = c.image.image;
    $(`review-${c.camera}-info`).textContent = `frame ${c.image.frame_id}` + (c.motion ? ` · eye ${c.motion.eye_state} ${c.motion.flags.join(" ")}` : "");
  }
  const end = m.gaze ? m.gaze.capture_ns : 0;
  drawPlots("review-", m.gaze_window, { left: m.motion_window[0], right: m.motion_window[1] }, end);
  const pose = m.gaze && m.gaze.pose;
  $("review-values").textContent = JSON.stringify({ gate, pose, missing: m.gaze && m.gaze.missing }, null, 1);
}

function scrubFromEvent(event) {
  const s = review.status;
  if (!s || s.state !== "ready") return;
  const rect = $("timeline").getBoundingClientRect();
  scrubTo(s.start_ns + (event.clientX - rect.left) / rect.width * (s.end_ns - s.start_ns));
}

// ---------------------------------------------------------------- start

function showTab(name) {
  $("live").hidden = name !== "live";
  $("review").hidden = name !== "review";
  $("tab-live").classList.toggle("active", name === "live");
  $("tab-review").classList.toggle("active", name === "review");
  if (name === "review") listRecordings();
}

$("tab-live").onclick = () => showTab("live");
$("tab-review").onclick = () => showTab("review");
$("review-open").onclick = openRecording;
$("timeline").onclick = scrubFromEvent;
$("scrub").oninput = () => {
  const s = review.status;
  if (s && s.state === "ready") scrubTo(s.start_ns + Number($("scrub").value) / 1000 * (s.end_ns - s.start_ns));
};

// Freshness is judged ten times a second, whatever arrives.
setInterval(showGate, 100);
setInterval(ack, ACK_EVERY_MS);
setInterval(() => {
  drawPlots("", live.gaze, live.motion, live.latestNs);
  drawGeometry();
  drawHealth();
}, 100);
showGate();
connect();
