// hmrcs operator console: the page of `hmrcs operate` (plain JavaScript, no build step, no
// external files). It draws the scene the server sends over the WebSocket at every
// animation frame, sends the person's input and the take-over / hand-back / pause / speed
// commands. The input: a key change at once; joystick moves coalesced to at most
// settings.pad_hz per second (the latest position, on a timer); and, when nothing else was
// sent for a period, the held direction at settings.input_hz as a heartbeat. Together they
// stay under the server's rate limit. The numbers (rates, speeds, the trail's spacing) come
// from the server's init message. window.hmrcs holds the page's state and its measured
// figures (frame rate, input latency) for the tests.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const H = (window.hmrcs = {
  scene: null, state: null, role: null, settings: null, ended: false, closed: false,
  result: null,
  log: [], stats: { fps: [], latencies: [], frames: 0, states: 0, sent: 0 },
});
const $ = (id) => document.getElementById(id);
const canvas = $("scene"), ctx = canvas.getContext("2d");
const pad = $("joystick"), padCtx = pad.getContext("2d");
let ws = null, trails = [], seq = 0, sentSeq = 0, keyTimes = new Map(), dirty = true;
let held = new Set(), padVector = null, audio = null, wasQueued = new Set();
let lastNeeded = new Map();  // robot → the last time (s, simulated) it waited or was driven

// ------------------------------------------------------------------ the connection
function connect() {
  ws = new WebSocket(`ws://${location.host}/ws?token=${encodeURIComponent(token)}`);
  ws.onmessage = (ev) => receive(JSON.parse(ev.data));
  ws.onclose = () => {  // (the panel keeps this status: nothing runs without the server)
    H.closed = true; dirty = true;
    note(H.ended ? "the server has stopped" : "connection closed", !H.ended);
  };
}

function send(message) {
  if (ws && ws.readyState === WebSocket.OPEN) { ws.send(JSON.stringify(message)); H.stats.sent++; }
}

function receive(m) {
  if (m.type === "init") {
    H.scene = m.scene; H.role = m.role; H.settings = m.settings;
    startHeartbeat(1000 / m.settings.input_hz);
    trails = m.scene.robots.map((_, r) => (m.trail[r] || []).slice());
    wasQueued = new Set(); lastNeeded = new Map();  // (a new episode's clock starts at 0)
    trailDrawn = []; staticKey = "";
    $("who").textContent = `${m.scene.scenario} · supervisor ${m.scene.supervisor} · ` +
      `human ${m.scene.human} · seed ${m.scene.seed}`;
    setRole(m.role);
    buildRows(); buildLegend(); resize();
  } else if (m.type === "state") {
    H.state = m; H.stats.states++; dirty = true;
    if (asked !== null && m.speed === asked) asked = null;
    extendTrails(m);
    for (const n of m.notes || []) note(n, true);
    if (m.applied_seq >= 0) {
      for (const [s, t0] of keyTimes) {
        if (s <= m.applied_seq) { H.stats.latencies.push(performance.now() - t0); keyTimes.delete(s); }
      }
    }
    alerts(m);
  } else if (m.type === "rejected") {
    note(`rejected: ${m.reason}`, true);
  } else if (m.type === "role") {
    setRole(m.role);
  } else if (m.type === "end") {
    H.ended = true; H.result = m.result; showEnd(m.result);
  }
}

function setRole(role) {
  H.role = role;
  $("role").textContent = role === "control" ? "you control this run" : "watching (read-only)";
  $("claim").classList.toggle("hidden", role === "control");
  dirty = true;  // (the controls' state is redrawn with the panel)
}

// ------------------------------------------------------------------ the person's input
const KEYS = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, 1], ArrowDown: [0, -1],
               a: [-1, 0], d: [1, 0], w: [0, 1], s: [0, -1] };

function direction() {
  if (padVector) return padVector;
  let x = 0, y = 0;
  for (const k of held) { x += KEYS[k][0]; y += KEYS[k][1]; }
  const n = Math.hypot(x, y);
  return n > 0 ? [x / n, y / n] : [0, 0];
}

let lastSent = [0, 0], lastSentAt = -Infinity, heartbeat = null;
function sendInput(changed) {
  if (H.role !== "control") return;
  const v = direction();
  if (changed || v[0] !== lastSent[0] || v[1] !== lastSent[1]) {
    seq++; keyTimes.set(seq, performance.now()); lastSent = v;
  }
  lastSentAt = performance.now();
  send({ type: "input", seq, vx: v[0], vy: v[1] });
}

function startHeartbeat(period) {  // the held input when nothing else went for a period
  clearInterval(heartbeat);
  heartbeat = setInterval(() => {
    if (performance.now() - lastSentAt >= period - 5) sendInput(false);
  }, period);
}

let asked = null;  // the speed last asked for (until the server's state says it)
function speedStep(dir) {
  if (!H.settings) return;
  const speeds = H.settings.speeds;
  const now = asked !== null ? asked : H.state ? H.state.speed : H.settings.speed;
  let i = speeds.findIndex((s) => s >= now - 1e-9);
  if (i < 0) i = speeds.length - 1;
  i = Math.max(0, Math.min(speeds.length - 1, i + dir));
  asked = speeds[i];
  send({ type: "speed", value: asked });
}

function playPause() {
  unlockAudio();
  const st = H.state;
  if (!st || !st.running) send({ type: st && st.reason === "paused" ? "resume" : "start" });
  else send({ type: "pause" });
}

function keyName(ev) {
  return ev.key.length === 1 ? ev.key.toLowerCase() : ev.key;
}

document.addEventListener("keydown", (ev) => {
  const k = keyName(ev);
  unlockAudio();
  if (k in KEYS) {
    ev.preventDefault();
    if (!held.has(k)) { held.add(k); sendInput(true); }
  } else if (/^[0-9]$/.test(k)) {
    send({ type: "take_over", robot: Number(k) });
  } else if (k === "h" || k === "Escape") {
    send({ type: "hand_back" });
  } else if (k === " ") {
    ev.preventDefault(); if (!ev.repeat) playPause();
  } else if (k === "-" || k === "_") {
    speedStep(-1);
  } else if (k === "+" || k === "=") {
    speedStep(1);
  }
});
document.addEventListener("keyup", (ev) => {
  const k = keyName(ev);
  if (held.delete(k)) sendInput(true);
});
window.addEventListener("blur", () => { if (held.size) { held.clear(); sendInput(true); } });

$("play").onclick = playPause;
$("slower").onclick = () => speedStep(-1);
$("faster").onclick = () => speedStep(1);
$("handback").onclick = () => send({ type: "hand_back" });
$("claim").onclick = () => send({ type: "claim" });

canvas.addEventListener("click", (ev) => {  // click a robot: take it over
  if (!H.state) return;
  const rect = canvas.getBoundingClientRect();
  const [x, y] = toWorld(ev.clientX - rect.left, ev.clientY - rect.top);
  let best = -1, bestD = 1.2;
  H.state.robots.forEach((r, i) => {
    const d = Math.hypot(r.p[0] - x, r.p[1] - y);
    if (d < bestD) { best = i; bestD = d; }
  });
  if (best >= 0) { unlockAudio(); send({ type: "take_over", robot: best }); }
});

// The joystick pad: the drag's offset from the centre, norm <= 1. A drag fires a pointermove
// per frame or more (60-144/s): the latest position is sent at most pad_hz times a second.
let padTimer = null, padSentAt = -Infinity;
function padEvent(ev) {
  const rect = pad.getBoundingClientRect(), r = rect.width / 2 - 8;
  let x = (ev.clientX - rect.left - rect.width / 2) / r;
  let y = -(ev.clientY - rect.top - rect.height / 2) / r;
  const n = Math.hypot(x, y);
  if (n > 1) { x /= n; y /= n; }
  padVector = [x, y];
  if (padTimer === null && H.settings) {
    const wait = Math.max(0, padSentAt + 1000 / H.settings.pad_hz - performance.now());
    padTimer = setTimeout(() => {
      padTimer = null; padSentAt = performance.now(); sendInput(true);
    }, wait);
  }
}
pad.addEventListener("pointerdown", (ev) => { pad.setPointerCapture(ev.pointerId); padEvent(ev); });
pad.addEventListener("pointermove", (ev) => { if (padVector) padEvent(ev); });
pad.addEventListener("pointerup", () => {  // the release at once
  clearTimeout(padTimer); padTimer = null; padVector = null; sendInput(true);
});

// ------------------------------------------------------------------ alerts (visible, audible)
function unlockAudio() {
  if (!audio && window.AudioContext) audio = new AudioContext();
  if (audio && audio.state === "suspended") audio.resume();
}

function beep() {
  if (!audio) return;
  const osc = audio.createOscillator(), gain = audio.createGain();
  osc.frequency.value = 880; gain.gain.value = 0.15;
  osc.connect(gain).connect(audio.destination);
  osc.start(); osc.stop(audio.currentTime + 0.18);
}

// A robot's alert (beep, "needs help" line) when it joins the queue, unless it waited or was
// driven within settings.alert_hold_s simulated seconds: a distress that flickers (or goes
// on for a step after a hand-back) does not alert faster than a person can act.
function alerts(st) {
  const queued = new Set(st.queue), hold = H.settings.alert_hold_s;
  for (const r of queued) {
    const last = lastNeeded.get(r);
    if (!wasQueued.has(r) && !(last !== undefined && st.t - last <= hold)) {
      beep(); note(`robot_${r} needs help`, true);
    }
  }
  for (const r of queued) lastNeeded.set(r, st.t);
  if (st.controlled >= 0) lastNeeded.set(st.controlled, st.t);
  wasQueued = queued;
  const box = $("alert");
  box.classList.toggle("busy", Boolean(st.busy));
  if (st.busy && st.controlled >= 0) {
    box.textContent = `you handed back robot_${st.controlled}: the knowledge base is ` +
      "memorizing your intervention; the run waits";
    box.classList.remove("hidden");
  } else if (st.queue.length && st.controlled < 0) {
    const r = st.queue[0];
    box.textContent = `⚠ robot_${r} needs help — press ${r} (or click it) to take over` +
      (st.queue.length > 1 ? ` · ${st.queue.length - 1} more waiting` : "");
    box.classList.remove("hidden");
  } else if (st.controlled >= 0) {
    box.textContent = `you drive robot_${st.controlled}: arrows / WASD, H to hand back` +
      (st.queue.length ? ` · ${st.queue.length} waiting` : "");
    box.classList.remove("hidden");
  } else box.classList.add("hidden");
  const mem = st.robots.map((r, i) => [r, i]).filter(([r]) => r.op === "memory");
  $("memory").classList.toggle("hidden", !mem.length);
  $("memory").textContent = mem.map(([r, i]) =>
    `the memory drives robot_${i} (KT${r.kb_memory >= 0 ? `, memory #${r.kb_memory}` : ""})`).join(" · ");
}

function note(text, bad) {
  H.log.push(text);
  const li = document.createElement("li");
  li.textContent = `${H.state ? H.state.t.toFixed(2) : "0.00"} s  ${text}`;
  if (bad) li.className = "bad";
  $("log").prepend(li);
  while ($("log").children.length > 60) $("log").lastChild.remove();
}

function setStatus(text, cls) {
  const el = $("status");
  el.textContent = text; el.className = `status ${cls}`;
}

// ------------------------------------------------------------------ the side panel
const OPERATOR = { idle: "–", deciding: "waiting for you", human: "you drive (HT)",
                   memory: "memory drives (KT)" };

// Every string from the server (scenario, robot, mode and metric names, reasons) enters the
// page as text (textContent, createTextNode), never as HTML: a scenario file, a recording or a
// knowledge base may hold any characters.
function el(tag, text, attrs) {
  const e = document.createElement(tag);
  if (text !== undefined && text !== null) e.textContent = String(text);
  for (const [k, v] of Object.entries(attrs || {})) e[k] = v;
  return e;
}

function buildRows() {
  const body = document.querySelector("#robots tbody");
  body.replaceChildren();
  H.scene.robots.forEach((name, i) => {
    const tr = el("tr"), key = el("td"), mode = el("td");
    key.appendChild(el("kbd", i));
    mode.appendChild(el("span", "–", { className: "chip" }));
    tr.append(key, el("td", name), mode);
    for (let k = 0; k < 6; k++) tr.appendChild(el("td"));
    body.appendChild(tr);
  });
}

function buildLegend() {
  const legend = $("legend"), c = H.scene.colours;
  legend.replaceChildren();
  for (const m of H.scene.mode_names) {
    const swatch = el("i");
    swatch.style.background = c[m];  // (CSSOM: not markup, allowed by the page's CSP)
    const item = el("span");
    item.append(swatch, document.createTextNode(m));
    legend.appendChild(item);
  }
  for (const text of ["✕ desired point ρ_md", "- - d_safe", "★ target"]) {
    legend.appendChild(el("span", text));
  }
}

// Black or white text, whichever reads better on a mode's colour (WCAG relative luminance).
function inkOn(hex) {
  const lin = (c) => { c /= 255; return c <= 0.03928 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4; };
  const n = parseInt(hex.slice(1), 16);
  const L = 0.2126 * lin(n >> 16) + 0.7152 * lin((n >> 8) & 255) + 0.0722 * lin(n & 255);
  return (L + 0.05) / 0.05 >= 1.05 / (L + 0.05) ? "#000" : "#fff";
}

function updatePanel(st) {
  const rows = document.querySelectorAll("#robots tbody tr");
  st.robots.forEach((r, i) => {
    const td = rows[i].children, chip = td[2].firstChild, colour = modeColour(r.mode);
    chip.textContent = r.mode || "·"; chip.style.background = colour;
    chip.style.color = inkOn(colour);
    const handedBack = st.busy && i === st.controlled;
    td[3].textContent = (handedBack ? "handed back: memorizing" : OPERATOR[r.op]) +
      (r.alive ? "" : " (stopped)");
    td[4].textContent = r.err.toFixed(2);
    td[5].textContent = r.distress_s.toFixed(1);
    td[6].textContent = r.wait_s !== undefined ? r.wait_s.toFixed(1) : "–";
    td[7].textContent = r.ht !== undefined ? r.ht : "–";
    td[8].textContent = r.kt !== undefined ? r.kt : "–";
    rows[i].className = r.op === "human" ? "driven" : r.op === "memory" ? "memory" :
      st.queue.includes(i) ? "asking" : "";
  });
  $("queue").textContent = "queue: " + (st.queue.length ? st.queue.map((r) =>
    `robot_${r} (${st.robots[r].distress_s.toFixed(1)} s)`).join(" → ") : "nobody waits");
  $("time").textContent = st.t.toFixed(2);
  $("stepms").textContent = st.step_ms.toFixed(2);
  $("speed").textContent = st.speed;
  const live = !H.closed && !H.ended;
  if (H.closed) setStatus(H.ended ? "the run has ended (server stopped)" :
                          "disconnected: the server stopped or the connection broke", "");
  else if (H.ended) setStatus("the run has ended", "");
  else setStatus(st.running ? "running" : st.reason, st.running ? "running" : st.busy ? "busy" : "");
  const play = $("play");
  play.textContent = !live ? "ended" : st.busy ? "wait…" : st.running ? "pause" :
    "▶ " + (st.reason === "paused" ? "resume" : "start");
  // a watcher's (and a stopped run's) controls are off: they would only be refused
  const control = live && H.role === "control";
  for (const id of ["play", "slower", "faster", "handback"]) $(id).disabled = !control;
  play.disabled = !control || st.busy;
}

function showEnd(result) {
  const ep = result.episodes[0], metrics = result.metrics, table = $("result");
  const fmt = (v) => v === null ? "–" : typeof v === "number" && !Number.isInteger(v) ? v.toFixed(2) : v;
  const head = el("tr");
  head.appendChild(el("th", "robot"));
  for (const m of metrics) {
    const name = m.name.replaceAll("_", "_\u200b");  // (a header may wrap after "_")
    head.appendChild(el("th", name + (m.unit ? ` (${m.unit})` : ""), { title: m.description }));
  }
  const row = (name, vals, cls) => {
    const tr = el("tr", null, { className: cls || "" });
    tr.appendChild(el("td", name));
    for (const m of metrics) tr.appendChild(el("td", fmt(vals[m.name])));
    return tr;
  };
  table.replaceChildren(head, ...Object.entries(ep.robots).map(([n, v]) => row(n, v)),
                        row("total", ep.total, "total"));
  $("end").classList.remove("hidden");
  dirty = true;
}

// ------------------------------------------------------------------ the scene
let view = { scale: 1, ox: 0, oy: 0 };
function resize() {
  const rect = canvas.getBoundingClientRect(), dpr = window.devicePixelRatio || 1;
  canvas.width = Math.round(rect.width * dpr); canvas.height = Math.round(rect.height * dpr);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  if (!H.scene) return;
  const [lx, ly, hx, hy] = H.scene.bounds;
  const scale = Math.min(rect.width / (hx - lx), rect.height / (hy - ly));
  view = { scale, ox: (rect.width - scale * (hx - lx)) / 2 - scale * lx,
           oy: (rect.height + scale * (hy - ly)) / 2 + scale * ly };
  dirty = true;
}
new ResizeObserver(resize).observe($("scene-box"));  // (any change of the canvas's box)

const toPx = (x, y) => [view.ox + view.scale * x, view.oy - view.scale * y];
const toWorld = (px, py) => [(px - view.ox) / view.scale, (view.oy - py) / view.scale];
// a mode's colour, as the server sends it (hmrcs_marl.style's, the videos' and figures' too);
// "" is the no-mode grey, also for a mode the table lacks
const modeColour = (m) => H.scene.colours[m || ""] || H.scene.colours[""];

function extendTrails(st) {  // the server's rule (web_operator.Console._extend_trail)
  const names = H.scene.mode_names, step = H.settings.trail_step_m;
  st.robots.forEach((r, i) => {
    const t = trails[i], m = names.indexOf(r.mode), last = t[t.length - 1];
    if (!last || Math.hypot(r.p[0] - last[0], r.p[1] - last[1]) >= step || m !== last[2]) {
      t.push([r.p[0], r.p[1], m]);
    }
  });
}

// Two cached layers under the robots: the static scene (grid, obstacles and their d_safe
// circles, targets; redrawn when an obstacle is first detected or the window resizes) and the
// trails (extended by their new stretches only). Each frame copies both and draws the robots.
const staticLayer = document.createElement("canvas"), trailLayer = document.createElement("canvas");
let staticKey = "", trailDrawn = [];

function layerContext(layer) {
  const c = layer.getContext("2d");
  if (layer.width !== canvas.width || layer.height !== canvas.height) {
    layer.width = canvas.width; layer.height = canvas.height;
  }
  c.setTransform(canvas.width / canvas.getBoundingClientRect().width, 0, 0,
                 canvas.height / canvas.getBoundingClientRect().height, 0, 0);
  return c;
}

function drawStatic(st, rect) {
  const sc = H.scene, s = view.scale, key = `${canvas.width}x${canvas.height}:` +
    (st ? st.detected.join() : "");
  if (key === staticKey) return;
  staticKey = key;
  const c = layerContext(staticLayer);
  c.clearRect(0, 0, rect.width, rect.height);
  c.strokeStyle = "#eee"; c.lineWidth = 1; c.fillStyle = "#999"; c.font = "11px sans-serif";
  const [lx, ly, hx, hy] = sc.bounds;  // a grid every 5 m, labelled in metres
  for (let x = Math.ceil(lx / 5) * 5; x <= hx; x += 5) {
    const [px] = toPx(x, 0); c.beginPath(); c.moveTo(px, 0); c.lineTo(px, rect.height); c.stroke();
    c.fillText(`${x} m`, px + 2, rect.height - 4);
  }
  for (let y = Math.ceil(ly / 5) * 5; y <= hy; y += 5) {
    const [, py] = toPx(0, y); c.beginPath(); c.moveTo(0, py); c.lineTo(rect.width, py); c.stroke();
    c.fillText(`${y} m`, 2, py - 2);
  }
  sc.obstacles.forEach(([x, y], j) => {  // black once detected, light grey before
    const [px, py] = toPx(x, y), known = !st || st.detected[j];
    c.strokeStyle = c.fillStyle = known ? "#111" : "#bbb";
    c.setLineDash([5, 4]); c.lineWidth = 1;
    c.beginPath(); c.arc(px, py, sc.d_safe * s, 0, 2 * Math.PI); c.stroke();
    c.setLineDash([]);
    c.beginPath(); c.arc(px, py, Math.max(sc.obstacle_radius * s, 3), 0, 2 * Math.PI); c.fill();
    c.fillStyle = "#666"; c.fillText(`o${j + 1}`, px - 6, py + sc.obstacle_radius * s + 12);
  });
  sc.targets.forEach(([x, y]) => star(c, ...toPx(x, y), 8, sc.target_colour));  // (style.TARGET_COLOUR)
}

function drawTrails(rect) {
  const sc = H.scene, c = layerContext(trailLayer);
  if (trailDrawn.length !== trails.length || trailLayer.dataset.key !== staticKey.split(":")[0]) {
    c.clearRect(0, 0, rect.width, rect.height);
    trailDrawn = trails.map(() => 1);
    trailLayer.dataset.key = staticKey.split(":")[0];
  }
  c.lineWidth = 2; c.lineJoin = "round";
  trails.forEach((t, r) => {  // each stretch in its mode's colour
    for (let k = trailDrawn[r]; k < t.length; k++) {
      c.strokeStyle = modeColour(sc.mode_names[t[k][2]]);
      c.beginPath(); c.moveTo(...toPx(t[k - 1][0], t[k - 1][1])); c.lineTo(...toPx(t[k][0], t[k][1]));
      c.stroke();
    }
    trailDrawn[r] = Math.max(1, t.length);
  });
}

function draw(now) {
  const sc = H.scene, st = H.state;
  const rect = canvas.getBoundingClientRect();
  ctx.clearRect(0, 0, rect.width, rect.height);
  if (!sc) return;
  drawStatic(st, rect); drawTrails(rect);
  ctx.drawImage(staticLayer, 0, 0, rect.width, rect.height);
  ctx.drawImage(trailLayer, 0, 0, rect.width, rect.height);
  if (!st) return;
  const s = view.scale, pulse = 0.5 + 0.5 * Math.sin(now / 150);
  ctx.font = "11px sans-serif";
  st.robots.forEach((r, i) => {
    const [px, py] = toPx(r.p[0], r.p[1]), [dx, dy] = toPx(r.d[0], r.d[1]);
    ctx.strokeStyle = "#0008"; ctx.lineWidth = 1;  // desired point and the tracking error
    ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(dx, dy); ctx.stroke();
    ctx.lineWidth = 2; ctx.beginPath();
    ctx.moveTo(dx - 5, dy - 5); ctx.lineTo(dx + 5, dy + 5); ctx.moveTo(dx - 5, dy + 5); ctx.lineTo(dx + 5, dy - 5);
    ctx.stroke();
    const rad = Math.max(sc.robot_radius * s, 8);
    if (st.queue.includes(i)) {  // in distress, waiting: a pulsing red ring
      ctx.strokeStyle = `rgba(211,47,47,${0.4 + 0.6 * pulse})`; ctx.lineWidth = 4;
      ctx.beginPath(); ctx.arc(px, py, rad + 6 + 5 * pulse, 0, 2 * Math.PI); ctx.stroke();
    }
    if (i === st.controlled) {  // yours: a thick ring and the input's arrow
      ctx.strokeStyle = "#4a148c"; ctx.lineWidth = 3;
      ctx.beginPath(); ctx.arc(px, py, rad + 5, 0, 2 * Math.PI); ctx.stroke();
      const v = st.input, L = 40;
      if (v[0] || v[1]) {
        ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(px + L * v[0], py - L * v[1]); ctx.stroke();
      }
    }
    ctx.fillStyle = modeColour(r.mode); ctx.strokeStyle = "#000"; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.arc(px, py, rad, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    ctx.fillStyle = "#fff"; ctx.font = "bold 11px sans-serif"; ctx.textAlign = "center";
    ctx.fillText(String(i), px, py + 4); ctx.textAlign = "start"; ctx.font = "11px sans-serif";
    ctx.fillStyle = "#000"; ctx.fillText(`robot_${i} ${r.mode || ""}`, px + rad + 3, py - rad);
  });
}

function star(c, x, y, r, fill) {
  c.beginPath();
  for (let k = 0; k < 10; k++) {
    const a = -Math.PI / 2 + (k * Math.PI) / 5, rr = k % 2 ? r / 2.4 : r;
    c.lineTo(x + rr * Math.cos(a), y + rr * Math.sin(a));
  }
  c.closePath(); c.fillStyle = fill; c.fill(); c.strokeStyle = "#000"; c.lineWidth = 0.8; c.stroke();
}

function drawPad() {
  const w = pad.width, c = w / 2;
  padCtx.clearRect(0, 0, w, w);
  padCtx.strokeStyle = "#90a4ae"; padCtx.beginPath(); padCtx.arc(c, c, c - 8, 0, 2 * Math.PI); padCtx.stroke();
  const v = direction();
  padCtx.fillStyle = H.state && H.state.controlled >= 0 ? "#4a148c" : "#90a4ae";
  padCtx.beginPath(); padCtx.arc(c + v[0] * (c - 8), c - v[1] * (c - 8), 10, 0, 2 * Math.PI); padCtx.fill();
}

// ------------------------------------------------------------------ the frame loop
let frames = 0, since = performance.now();
function frame(now) {
  frames++; H.stats.frames++;
  if (now - since >= 1000) {
    const fps = (1000 * frames) / (now - since);
    H.stats.fps.push(fps); $("fps").textContent = fps.toFixed(0);
    frames = 0; since = now;
  }
  if (H.state && dirty) { updatePanel(H.state); dirty = false; }
  else if (!H.state && dirty && H.closed) { setStatus("disconnected", ""); dirty = false; }
  draw(now); drawPad();
  requestAnimationFrame(frame);
}
connect();
requestAnimationFrame(frame);
