// The live view: polls the recorder for figures and pictures, at most every 50 ms, and
// waits for each answer before asking again, so a slow browser asks less instead of
// queueing requests; a hidden tab is throttled by the browser and costs nothing.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const MIN_INTERVAL_MS = 50;
let frameUrl = null;
let shownFrame = null;

function $(id) { return document.getElementById(id); }

async function get(path) {
  const res = await fetch(path, { headers: { "X-Evpr-Token": token }, cache: "no-store" });
  if (!res.ok) {
    throw new Error(`${path}: ${res.status}`);
  }
  return res;
}

async function image(path, img, old) {
  const blob = await (await get(path)).blob();
  const url = URL.createObjectURL(blob);
  img.src = url;
  if (old) { URL.revokeObjectURL(old); }
  return url;
}

// The event picture comes as grey polarity codes (code × code_step); colour it here with
// the recorder's palette, which saves the recorder the work.
async function drawEvents(st) {
  const blob = await (await get("/api/events.png")).blob();
  const bitmap = await createImageBitmap(blob);
  const canvas = $("events");
  canvas.width = bitmap.width;
  canvas.height = bitmap.height;
  const ctx = canvas.getContext("2d", { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  bitmap.close();
  const img = ctx.getImageData(0, 0, canvas.width, canvas.height);
  const px = img.data;
  const palette = st.palette;
  const last = palette.length - 1;
  for (let i = 0; i < px.length; i += 4) {
    const c = palette[Math.min(last, Math.round(px[i] / st.code_step))];
    px[i] = c[0]; px[i + 1] = c[1]; px[i + 2] = c[2]; px[i + 3] = 255;
  }
  ctx.putImageData(img, 0, 0);
}

function rate(hz) {
  if (hz >= 1e6) { return `${(hz / 1e6).toFixed(2)} Mev/s`; }
  if (hz >= 1e3) { return `${(hz / 1e3).toFixed(1)} kev/s`; }
  return `${hz.toFixed(0)} ev/s`;
}

function bytes(n) {
  if (n === null || n === undefined) { return "–"; }
  if (n >= 1e9) { return `${(n / 1e9).toFixed(2)} GB`; }
  return `${(n / 1e6).toFixed(1)} MB`;
}

function drawHistory(rates) {
  const canvas = $("rate-history");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!rates || rates.length < 2) { return; }
  const top = Math.max(...rates, 1);
  ctx.strokeStyle = "#48b0ff";
  ctx.beginPath();
  rates.forEach((r, i) => {
    const x = (i / (rates.length - 1)) * (canvas.width - 1);
    const y = canvas.height - 1 - (r / top) * (canvas.height - 2);
    if (i === 0) { ctx.moveTo(x, y); } else { ctx.lineTo(x, y); }
  });
  ctx.stroke();
}

function num(x, digits) {
  return x === null || x === undefined ? "–" : Number(x).toPrecision(digits);
}

// The latest answer of `evpr-dataset localize` (absent while only recording).
function showLocalization(a) {
  const panel = $("localization");
  panel.hidden = !a;
  if (!a) { return; }
  $("loc-place").textContent = `${a.place} · ${a.method}`;
  $("loc-reference").textContent = String(a.reference_place);
  $("loc-distance").textContent = `${num(a.distance, 4)} · ${num(a.margin, 3)}`;
  const late = a.latency_ms !== null && a.latency_ms > a.budget_ms;
  const lat = $("loc-latency");
  lat.textContent = `${a.latency_ms === null ? "–" : a.latency_ms.toFixed(0) + " ms"} · ` +
    `${a.compute_ms.toFixed(0)} ms`;
  lat.className = late ? "bad" : "";
  const counts = $("loc-counts");
  counts.textContent = `${a.answered} · ${a.dropped}` +
    (a.skipped_events ? ` (${a.skipped_events.toLocaleString()} events not handed over)` : "");
  counts.className = a.dropped ? "bad" : "";
  panel.dataset.place = String(a.place);
}

function show(st) {
  const s = st.status;
  const m = st.minute;
  if (s) {
    $("elapsed").textContent = `${s.elapsed_s.toFixed(1)} s · ${s.events.toLocaleString()} events · ${s.frames} frames`;
    $("rate").textContent = `${rate(s.event_rate_hz)} · ${s.frame_rate_hz.toFixed(1)} fps · queue ${s.queue_depth}/${s.queue_capacity}`;
  }
  if (m) {
    $("minute").textContent = `mean ${rate(m.mean_event_rate_hz)} · max ${rate(m.max_event_rate_hz)}`;
    const drops = $("drops");
    drops.textContent = `${m.dropped_transfers} transfers · ${m.dropped_events.toLocaleString()} events`;
    drops.className = m.dropped_transfers || m.dropped_events ? "bad" : "";
    $("lag").textContent = `max ${m.max_queue_lag_ms.toFixed(1)} ms · max queue ${m.max_queue_depth}`;
    drawHistory(m.event_rate_hz);
  }
  const g = st.gps;
  $("gps").textContent = g && g.status >= 0 && g.latitude_deg !== null
    ? `${g.latitude_deg.toFixed(6)}, ${g.longitude_deg.toFixed(6)}` +
      (g.altitude_m !== null ? ` · ${g.altitude_m.toFixed(1)} m` : "")
    : "no fix";
  $("file").textContent = st.disk.path ? `${st.disk.path} · ${bytes(st.disk.file_bytes)}` : "–";
  $("disk").textContent = bytes(st.disk.free_bytes);
  const f = st.frame;
  if (f) {
    $("frame-info").textContent = `#${f.index} · exposure ${(f.exposure_us / 1000).toFixed(1)} ms`;
  }
  showLocalization(st.localization);
  document.body.dataset.snapshot = String(st.snapshot);
  document.body.dataset.events = String(st.events_seen);
}

async function tick() {
  const started = performance.now();
  const conn = $("conn");
  try {
    const st = await (await get("/api/state")).json();
    show(st);
    await drawEvents(st);
    if (st.frame && st.frame.index !== shownFrame) {
      frameUrl = await image("/api/frame.png", $("frame"), frameUrl);
      shownFrame = st.frame.index;
      $("frame").dataset.index = String(shownFrame);
    }
    conn.dataset.state = st.finished ? "finished" : "live";
    conn.textContent = st.finished ? "recording finished" : "live";
    document.body.dataset.ready = "1";
  } catch (err) {
    conn.dataset.state = "lost";
    conn.textContent = `no answer from the recorder (${err.message}); retrying`;
  }
  setTimeout(tick, Math.max(0, MIN_INTERVAL_MS - (performance.now() - started)));
}

tick();
