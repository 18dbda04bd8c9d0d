// evpr-dataset annotate: the zoomable timeline of one traverse.  Pure drawing over a
// view window [v0, v1] of the recording (µs); the page owns the state and the input.
"use strict";

(function (root) {
  const TICKS_S = [0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600];

  // Seconds as the axis writes them: 75.5 -> "1:15.5", 12 -> "0:12".
  function clock(s, step) {
    const neg = s < 0 ? "-" : "";
    s = Math.abs(s);
    const m = Math.floor(s / 60);
    const rest = s - m * 60;
    const dec = step < 1 ? 1 : 0;
    const sec = rest.toFixed(dec).padStart(dec ? 4 : 2, "0");
    return `${neg}${m}:${sec}`;
  }

  // A tick spacing giving labels about `px` pixels apart.
  function tickStep(spanUs, width, px) {
    const want = (spanUs / 1e6) * (px / Math.max(width, 1));
    return TICKS_S.find((t) => t >= want) || TICKS_S[TICKS_S.length - 1];
  }

  // Draw: opts = {start_us, view: [v0, v1], rates, bin_us, stationary, marks: [{t_us, id,
  // color, width}], cursor, prediction: {t_us, sigma_us} | null, match_us | null}.
  function draw(canvas, opts) {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(canvas.clientWidth, 10);
    const h = canvas.clientHeight || 72;
    if (canvas.width !== Math.round(w * dpr)) canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    const g = canvas.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const [v0, v1] = opts.view;
    const span = Math.max(v1 - v0, 1);
    const x = (t) => ((t - v0) / span) * w;
    const axis = 14;        // the time axis along the bottom
    const top = 14;         // the ids along the top
    const base = h - axis;
    g.fillStyle = "rgba(240, 160, 48, 0.22)";
    for (const p of opts.stationary) {
      const x0 = x(p.start_us), x1 = x(p.end_us);
      if (x1 >= 0 && x0 <= w) g.fillRect(x0, 0, Math.max(x1 - x0, 1), base);
    }
    // event rate: the bins inside the view, at most one bar per pixel column
    const rates = opts.rates;
    const i0 = Math.max(0, Math.floor((v0 - opts.start_us) / opts.bin_us));
    const i1 = Math.min(rates.length, Math.ceil((v1 - opts.start_us) / opts.bin_us) + 1);
    let peak = 1;
    for (let i = i0; i < i1; i++) peak = Math.max(peak, rates[i]);
    g.fillStyle = "#5b6b86";
    for (let i = i0; i < i1; i++) {
      const a = x(opts.start_us + i * opts.bin_us), b = x(opts.start_us + (i + 1) * opts.bin_us);
      const bh = (rates[i] / peak) * (base - top);
      if (bh > 0) g.fillRect(a, base - bh, Math.max(b - a, 1), bh);
    }
    g.fillStyle = "#9aa1ad";
    g.font = "10px sans-serif";
    g.textBaseline = "alphabetic";
    // time axis: seconds from the recording's start
    const step = tickStep(span, w, 70);
    const s0 = Math.ceil((v0 - opts.start_us) / 1e6 / step) * step;
    g.strokeStyle = "#3a404b";
    g.lineWidth = 1;
    for (let s = s0; opts.start_us + s * 1e6 <= v1; s += step) {
      const tx = x(opts.start_us + s * 1e6);
      g.beginPath(); g.moveTo(tx, base); g.lineTo(tx, base + 4); g.stroke();
      g.fillText(clock(s, step), tx + 2, h - 2);
    }
    // the prediction: a band one standard deviation each side, dashed at its centre
    if (opts.prediction) {
      const p = opts.prediction;
      const a = x(p.t_us - p.sigma_us), b = x(p.t_us + p.sigma_us);
      g.fillStyle = "rgba(77, 163, 255, 0.18)";
      g.fillRect(a, 0, Math.max(b - a, 2), base);
    }
    const target = opts.match_us !== null && opts.match_us !== undefined ? opts.match_us
      : opts.prediction ? opts.prediction.t_us : null;
    if (target !== null) {
      g.strokeStyle = "#4da3ff"; g.lineWidth = 2; g.setLineDash([4, 3]);
      g.beginPath(); g.moveTo(x(target), 0); g.lineTo(x(target), base); g.stroke();
      g.setLineDash([]);
    }
    // landmarks, with their ids where there is room
    let lastLabel = -Infinity;
    for (const m of opts.marks) {
      const mx = x(m.t_us);
      if (mx < -2 || mx > w + 2) continue;
      g.strokeStyle = m.color;
      g.lineWidth = m.width;
      g.beginPath(); g.moveTo(mx, top - 2); g.lineTo(mx, base); g.stroke();
      const tw = g.measureText(m.id).width;
      if (mx - tw / 2 > lastLabel + 3) {
        g.fillStyle = m.color;
        g.fillText(m.id, Math.min(Math.max(mx - tw / 2, 0), w - tw), 10);
        lastLabel = mx + tw / 2;
      }
    }
    g.fillStyle = "#9aa1ad";
    const peakText = `${(peak / 1e6).toFixed(2)} Mev/s`;
    g.fillText(peakText, w - g.measureText(peakText).width - 4, top + 10);
    const cx = x(opts.cursor);
    g.strokeStyle = "#ff5a5a"; g.lineWidth = 2;
    g.beginPath(); g.moveTo(cx, 0); g.lineTo(cx, base); g.stroke();
  }

  // The view zoomed by `factor` (<1 zooms in) around time `at`, kept inside [lo, hi].
  function zoom(view, factor, at, lo, hi, minSpan) {
    const span = Math.min(Math.max((view[1] - view[0]) * factor, minSpan), hi - lo);
    const u = (at - view[0]) / Math.max(view[1] - view[0], 1);
    let v0 = at - u * span;
    v0 = Math.min(Math.max(v0, lo), hi - span);
    return [v0, v0 + span];
  }

  // The view moved so that `t` is inside it (paged, so the view does not crawl).
  function follow(view, t, lo, hi) {
    const span = view[1] - view[0];
    if (t >= view[0] && t <= view[1]) return view;
    let v0 = t - span * 0.25;
    v0 = Math.min(Math.max(v0, lo), hi - span);
    return [v0, v0 + span];
  }

  root.EvprTimeline = { draw, zoom, follow, clock, tickStep };
})(typeof window !== "undefined" ? window : globalThis);
