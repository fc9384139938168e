// physkel view: live skeletons from the viewer's WebSocket. Frames arrive as protocol-v1 msgpack bytes
// (docs/protocol.md), status and info as JSON text. The 3D view is a plain 2D canvas with our own
// perspective projection (no WebGL needed, so it also runs on machines without a GPU); drag orbits,
// the wheel zooms. Raw input is drawn in grey beside the corrected skeleton, which is coloured by state.
"use strict";

const STATE_COLOURS = ["#3fbf5f", "#e0c040", "#ff3b3b", "#5a8cff"];   // valid, inferred, repaired, held
const RAW_COLOUR = "#8a8a8a";
const BACKGROUND = "#101418";
const JOINTS = { kinect_v2: 25, kinect_v1: 20, nite2: 15 };
const RAW_GAP = 0.7;           // m along the sensor's x between the corrected bodies and their raw twins
const HISTORY = 150;           // frames of torque kept per joint for the strips (5 s at 30 Hz)

const scene = document.getElementById("scene");
const strips = document.getElementById("torques");
const statusLine = document.getElementById("status");
const picker = document.getElementById("sensor");

const camera = { yaw: 0.5, pitch: 0.3, dist: 4.5, target: null, rawOffset: null };
const sensors = new Map();     // name -> { info, status, frame, latency: [], arrivals: [], history: Map }
let shown = null;
let socketState = "connecting";
let dropped = 0;                // messages the page could not use (logged on the console)
// For tests and curious users: what the last draw put where (CSS pixels of the scene canvas).
// `paused` (the space bar) freezes the picture while frames keep arriving.
window.physkelView = { frames: 0, joints: [], raw: [], paused: false };

function sensorEntry(name) {
  if (!sensors.has(name)) {
    sensors.set(name, { info: null, status: null, frame: null, latency: [], arrivals: [], history: new Map() });
    const option = document.createElement("option");
    option.value = option.textContent = name;
    picker.appendChild(option);
    if (shown === null) shown = name;
  }
  return sensors.get(name);
}
picker.addEventListener("change", () => {
  shown = picker.value; camera.target = camera.rawOffset = null; draw();
});

function floats(bytes) {       // a little-endian float32 blob; copied, since msgpack need not align it
  return new Float32Array(bytes.slice().buffer);
}

function decodeFrame(buffer) {
  const m = MessagePack.decode(new Uint8Array(buffer), { useBigInt64: true });
  if (m.v !== 1 || !(m.layout in JOINTS)) throw new Error(`unsupported message v=${m.v} layout=${m.layout}`);
  m.bodies = m.bodies.map(b => ({
    id: String(b.id), joints: floats(b.joints), raw: floats(b.raw), state: b.state, torque: floats(b.torque),
    threshold: b.threshold ? floats(b.threshold) : null,
  }));
  return m;
}

function onFrame(m) {
  window.physkelView.frames += 1;
  if (window.physkelView.paused) return;
  const s = sensorEntry(m.sensor);
  const now = Date.now() / 1000;
  s.frame = m;
  s.arrivals.push(now);
  while (s.arrivals.length && now - s.arrivals[0] > 2) s.arrivals.shift();
  if (m.wall !== undefined) {
    s.latency.push(1000 * (now - m.wall));
    if (s.latency.length > 60) s.latency.shift();
  }
  for (const b of m.bodies) {
    let h = s.history.get(b.id);
    if (!h) s.history.set(b.id, h = { torque: [], threshold: [], state: [] });
    h.torque.push(b.torque); h.threshold.push(b.threshold); h.state.push(b.state);
    if (h.torque.length > HISTORY) { h.torque.shift(); h.threshold.shift(); h.state.shift(); }
    h.seen = now;
  }
  for (const [id, h] of s.history) if (now - h.seen > 5) s.history.delete(id);
  draw();
}

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { socketState = "live"; drawStatus(); };
  ws.onmessage = ev => {
    try {             // a message the page cannot use is dropped (and counted); the next one is drawn
      if (typeof ev.data === "string") {
        const m = JSON.parse(ev.data);
        const s = sensorEntry(m.sensor);
        if (m.kind === "info") s.info = m; else if (m.kind === "status") s.status = m;
        drawStatus();
      } else {
        onFrame(decodeFrame(ev.data));
      }
    } catch (e) {
      dropped += 1;
      if (dropped === 1 || dropped % 100 === 0) console.warn(`physkel view: message dropped (${dropped}): ${e}`);
    }
  };
  ws.onclose = () => { socketState = "reconnecting"; drawStatus(); setTimeout(connect, 1000); };
}

// -- the 3D view
function fitCanvas(canvas, cssHeight) {
  const ratio = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = cssHeight === undefined ? canvas.clientHeight : cssHeight;
  if (cssHeight !== undefined) canvas.style.height = `${h}px`;
  if (canvas.width !== Math.round(w * ratio) || canvas.height !== Math.round(h * ratio)) {
    canvas.width = Math.round(w * ratio); canvas.height = Math.round(h * ratio);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  return [ctx, w, h];
}

function projector(w, h) {
  // camera orbiting camera.target; the sensor's x points to its left, so the screen's x is -x
  const [tx, ty, tz] = camera.target;
  const cy = Math.cos(camera.yaw), sy = Math.sin(camera.yaw), cp = Math.cos(camera.pitch), sp = Math.sin(camera.pitch);
  const focal = 0.9 * Math.min(w, h);
  return (x, y, z) => {
    const rx = -(x - tx), ry = y - ty, rz = z - tz;
    const x1 = cy * rx - sy * rz, z1 = sy * rx + cy * rz;         // yaw about y
    const y2 = cp * ry - sp * z1, z2 = sp * ry + cp * z1;          // pitch about x
    const depth = z2 + camera.dist;
    if (depth < 0.05) return null;
    return [w / 2 + focal * x1 / depth, h / 2 - focal * y2 / depth, depth];
  };
}

// The raw skeletons stand together beside the corrected ones, as a group: shifted by the width of all
// the bodies plus a gap, so that with several people no raw skeleton lands on a corrected one.
function rawOffset(frame) {
  let low = Infinity, high = -Infinity;
  for (const b of frame.bodies) for (let k = 0; k < b.joints.length; k += 3) {
    low = Math.min(low, b.joints[k]); high = Math.max(high, b.joints[k]);
  }
  return Number.isFinite(low) ? high - low + RAW_GAP : RAW_GAP;
}

function centre(frame, offset) {
  let n = 0, x = 0, y = 0, z = 0;
  for (const b of frame.bodies) for (let k = 0; k < b.joints.length; k += 3) {
    x += b.joints[k]; y += b.joints[k + 1]; z += b.joints[k + 2]; n += 1;
  }
  return n ? [x / n + offset / 2, y / n, z / n] : null;
}

const smooth = (old, now) => (old === null ? now : 0.9 * old + 0.1 * now);   // no jumps from one frame's outlier

function drawSkeleton(ctx, project, positions, parents, colourOf, radiusOf, offset, placed) {
  const n = positions.length / 3;
  const at = [];
  for (let k = 0; k < n; k++) {
    const x = positions[3 * k], y = positions[3 * k + 1], z = positions[3 * k + 2];
    at.push(Number.isFinite(x) && Number.isFinite(y) && Number.isFinite(z) ? project(x + offset, y, z) : null);
  }
  ctx.lineWidth = 3; ctx.lineCap = "round";
  if (parents) for (let k = 0; k < n; k++) {
    const p = parents[k];
    if (p < 0 || !at[k] || !at[p]) continue;
    ctx.strokeStyle = colourOf(k);
    ctx.beginPath(); ctx.moveTo(at[k][0], at[k][1]); ctx.lineTo(at[p][0], at[p][1]); ctx.stroke();
  }
  for (let k = 0; k < n; k++) {
    if (!at[k]) continue;
    const r = radiusOf(k);
    ctx.fillStyle = colourOf(k);
    ctx.beginPath(); ctx.arc(at[k][0], at[k][1], r, 0, 2 * Math.PI); ctx.fill();
    placed.push([at[k][0], at[k][1]]);
  }
  return at;
}

function drawFloor(ctx, project, frame) {
  let low = Infinity;
  for (const b of frame.bodies) for (let k = 1; k < b.joints.length; k += 3) low = Math.min(low, b.joints[k]);
  if (!Number.isFinite(low)) return;
  const [cx, , cz] = camera.target;
  ctx.strokeStyle = "#26303a"; ctx.lineWidth = 1;
  for (let i = -5; i <= 5; i++) {
    for (const [a, b] of [[[cx + i * 0.5, low, cz - 2.5], [cx + i * 0.5, low, cz + 2.5]],
                          [[cx - 2.5, low, cz + i * 0.5], [cx + 2.5, low, cz + i * 0.5]]]) {
      const p = project(...a), q = project(...b);
      if (!p || !q) continue;
      ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
    }
  }
}

function drawScene() {
  const [ctx, w, h] = fitCanvas(scene);
  ctx.fillStyle = BACKGROUND; ctx.fillRect(0, 0, w, h);
  const s = shown && sensors.get(shown);
  const frame = s && s.frame;
  if (!frame || !frame.bodies.length) {
    ctx.fillStyle = "#6b7785"; ctx.font = "16px system-ui, sans-serif";
    ctx.fillText(frame ? "no bodies in view" : "waiting for frames...", 20, 30);
    window.physkelView.joints = []; window.physkelView.raw = [];
    return;
  }
  camera.rawOffset = smooth(camera.rawOffset, rawOffset(frame));
  const c = centre(frame, camera.rawOffset);
  camera.target = camera.target ? camera.target.map((v, i) => smooth(v, c[i])) : c;
  const project = projector(w, h);
  drawFloor(ctx, project, frame);
  const parents = s.info && s.info.layout === frame.layout ? s.info.parents : null;
  const joints = [], raw = [];
  for (const b of frame.bodies) {
    drawSkeleton(ctx, project, b.raw, parents, () => RAW_COLOUR, () => 4, camera.rawOffset, raw);
    const at = drawSkeleton(ctx, project, b.joints, parents, k => STATE_COLOURS[b.state[k]] || "#fff",
                            k => (b.state[k] === 2 ? 7 : 5), 0, joints);
    ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 2;     // repaired joints: ringed, to be seen at once
    for (let k = 0; k < at.length; k++) if (at[k] && b.state[k] === 2) {
      ctx.beginPath(); ctx.arc(at[k][0], at[k][1], 11, 0, 2 * Math.PI); ctx.stroke();
    }
    const head = at.reduce((top, p) => (p && (!top || p[1] < top[1]) ? p : top), null);
    if (head) {
      ctx.fillStyle = "#aab4bf"; ctx.font = "12px system-ui, sans-serif";
      ctx.fillText(`body ${b.id.slice(-6)}`, head[0] - 30, head[1] - 18);
    }
  }
  window.physkelView.joints = joints; window.physkelView.raw = raw;
}

// -- torque strips: one row per joint of the first body, |torque| over time against its threshold
function drawStrips() {
  const s = shown && sensors.get(shown);
  const frame = s && s.frame;
  const body = frame && frame.bodies[0];
  const n = frame ? JOINTS[frame.layout] : 0;
  const row = 26;
  const [ctx, w, h] = fitCanvas(strips, Math.max(row * n + 24, 40));
  ctx.fillStyle = BACKGROUND; ctx.fillRect(0, 0, w, h);
  ctx.font = "11px system-ui, sans-serif";
  if (!body) { ctx.fillStyle = "#6b7785"; ctx.fillText("torques: no body", 8, 20); return; }
  const hist = s.history.get(body.id);
  const names = s.info && s.info.layout === frame.layout ? s.info.joints : null;
  ctx.fillStyle = "#aab4bf";
  ctx.fillText(`torque per joint, body ${body.id.slice(-6)} (N m; root: N)`, 8, 14);
  const left = 104, right = w - 8, len = hist ? hist.torque.length : 0;
  for (let k = 0; k < n; k++) {
    const top = 20 + k * row, bottom = top + row - 4;
    let peak = 1e-6;
    for (let i = 0; i < len; i++) {
      peak = Math.max(peak, hist.torque[i][k], hist.threshold[i] ? hist.threshold[i][k] : 0);
    }
    const yOf = v => bottom - (bottom - top) * Math.min(v / peak, 1);
    const xOf = i => left + (right - left) * (i + HISTORY - len) / (HISTORY - 1);
    ctx.fillStyle = "#161c22"; ctx.fillRect(left, top, right - left, bottom - top);
    ctx.fillStyle = STATE_COLOURS[body.state[k]] || "#fff";
    ctx.fillText(names ? names[k] : `joint ${k}`, 6, bottom - 11);
    if (hist && hist.threshold[len - 1]) {
      ctx.strokeStyle = "#c9cfd6"; ctx.setLineDash([4, 3]); ctx.lineWidth = 1; ctx.beginPath();
      let started = false;
      for (let i = 0; i < len; i++) {
        const thr = hist.threshold[i] ? hist.threshold[i][k] : 0;
        if (thr <= 0) { started = false; continue; }
        if (started) ctx.lineTo(xOf(i), yOf(thr)); else { ctx.moveTo(xOf(i), yOf(thr)); started = true; }
      }
      ctx.stroke(); ctx.setLineDash([]);
    }
    ctx.lineWidth = 1.5;
    for (let i = 1; i < len; i++) {
      ctx.strokeStyle = STATE_COLOURS[hist.state[i][k]] || "#fff";
      ctx.beginPath(); ctx.moveTo(xOf(i - 1), yOf(hist.torque[i - 1][k])); ctx.lineTo(xOf(i), yOf(hist.torque[i][k]));
      ctx.stroke();
    }
    const thr = body.threshold ? body.threshold[k] : 0;
    const num = v => (v < 10 ? v.toFixed(1) : v.toFixed(0));
    ctx.fillStyle = "#7f8a96";
    ctx.fillText(`${num(body.torque[k])}${thr > 0 ? " / " + num(thr) : ""}`, 6, bottom);
  }
}

function median(values) {
  if (!values.length) return NaN;
  const v = [...values].sort((a, b) => a - b);
  return v[Math.floor(v.length / 2)];
}

function drawStatus() {
  const s = shown && sensors.get(shown);
  if (!s) { statusLine.textContent = `${socketState}; waiting for a sensor...`; return; }
  const st = s.status || {};
  const span = s.arrivals.length > 2 ? s.arrivals.at(-1) - s.arrivals[0] : 0;
  const here = span > 0 ? (s.arrivals.length - 1) / span : 0;
  const latency = median(s.latency);
  const bodies = s.frame ? s.frame.bodies.length : 0;
  const repaired = s.frame ? s.frame.bodies.reduce((n, b) => n + b.state.filter(x => x === 2).length, 0) : 0;
  statusLine.textContent = [
    `sensor ${st.state || "?"}`,
    `${(st.fps || 0).toFixed(1)} fps at the daemon, ${here.toFixed(1)} here`,
    `${bodies} bod${bodies === 1 ? "y" : "ies"}`,
    `${repaired} joints repaired now`,
    `latency ${Number.isFinite(latency) ? latency.toFixed(1) + " ms" : "n/a"}`,
    `pipeline p50 ${st.pipeline_ms ? st.pipeline_ms.p50.toFixed(2) : "?"} ms`,
    `frames ${st.frames ?? "?"}`,
    `view ${socketState}`,
  ].join("  |  ");
}

function draw() { drawScene(); drawStrips(); drawStatus(); }

// -- orbit: drag to turn, wheel to zoom, double-click to reset
let drag = null;
scene.addEventListener("pointerdown", e => { drag = [e.clientX, e.clientY]; scene.setPointerCapture(e.pointerId); });
scene.addEventListener("pointerup", () => { drag = null; });
scene.addEventListener("pointermove", e => {
  if (!drag) return;
  camera.yaw += 0.01 * (e.clientX - drag[0]);
  camera.pitch = Math.max(-1.4, Math.min(1.4, camera.pitch + 0.01 * (e.clientY - drag[1])));
  drag = [e.clientX, e.clientY];
  drawScene();
});
scene.addEventListener("wheel", e => {
  e.preventDefault();
  camera.dist = Math.max(1, Math.min(20, camera.dist * Math.exp(0.001 * e.deltaY)));
  drawScene();
}, { passive: false });
scene.addEventListener("dblclick", () => { Object.assign(camera, { yaw: 0.5, pitch: 0.3, dist: 4.5 }); drawScene(); });
window.addEventListener("resize", draw);
window.addEventListener("keydown", e => {
  if (e.code === "Space") { e.preventDefault(); window.physkelView.paused = !window.physkelView.paused; }
});

draw();
connect();
