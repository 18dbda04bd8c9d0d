// evpr-dataset annotate: the page.  Talks only to the server that served it; every API
// request carries the access token in a header, every change is saved at once.
"use strict";

(function () {
  const TOKEN = new URLSearchParams(location.search).get("token") || "";
  const ROLES = ["query", "reference"];
  const OTHER = { query: "reference", reference: "query" };
  const JUMP_US = 1000000;
  const BIG_JUMP_US = 10000000;
  const FINE_STEP = 5;  // frames, ↑ ↓
  const LABEL_SAVE_MS = 400;

  const st = {
    setup: null,
    active: "query",
    t: { query: 0, reference: 0 },
    frames: { query: [], reference: [] },
    timeline: { query: null, reference: null },
    source: { query: "auto", reference: "auto" },
    stretch: false,
    sync: false,
    saved: null,        // last state the server acknowledged: {revision, query, reference, ...}
    desired: null,      // local rows not yet acknowledged, or null
    undo: [],
    selected: null,
    pick: undefined,    // the annotator's pairing choice: undefined none, null a new id, or an id
    saving: false,
    match: null,
    labelTimer: null,
    redo: [],
    view: { query: null, reference: null },     // the timelines' zoom windows [v0, v1] (µs)
    thumbs: { query: [], reference: [] },
    speed: 1,
    playing: null,      // {role, timer, from_t, from_wall} while playing
    returnTo: null,     // the traverse M goes back to after a mark that G led to
    imgZoom: 1,
    guide: true,
    metaDesired: null,  // header fields not yet saved: {query: {...}, reference: {...}}
    stopStart: { query: null, reference: null },
  };
  const SPEEDS = [0.25, 0.5, 1, 2, 4, 8, 16];
  const Timeline = window.EvprTimeline;

  const $ = (sel, root) => (root || document).querySelector(sel);
  const Pairing = window.EvprPairing;
  const viewer = (role) => $(`#viewer-${role}`);

  // --- server ---------------------------------------------------------------------

  async function api(path, opts) {
    opts = opts || {};
    const headers = Object.assign({ "X-Evpr-Token": TOKEN }, opts.headers || {});
    return fetch(path, Object.assign({ cache: "no-store" }, opts, { headers }));
  }

  async function getJson(path) {
    const res = await api(path);
    const body = await res.json();
    if (!res.ok) throw new Error(body.error || res.statusText);
    return body;
  }

  // --- small helpers --------------------------------------------------------------

  const clone = (rows) => ({
    query: rows.query.map((r) => Object.assign({}, r)),
    reference: rows.reference.map((r) => Object.assign({}, r)),
  });
  // An undo step: the rows and the file details (traverse, annotator, stops) as they were.
  const step_ = (rows) => Object.assign(clone(rows), {
    meta: JSON.parse(JSON.stringify({ query: metaOf("query"), reference: metaOf("reference") })),
  });
  const current = () => st.desired || { query: st.saved.query, reference: st.saved.reference };
  const info = (role) => st.setup[role];
  const rel = (role, t) => (t - info(role).start_us) / 1e6;
  const fmt = (role, t) => `${rel(role, t).toFixed(3)} s`;
  const byTime = (a, b) => a.t_us - b.t_us;

  function clampT(role, t) {
    const s = info(role);
    return Math.min(Math.max(Math.round(t), s.start_us), s.end_us);
  }

  // Index of the last frame at or before t (-1 when t is before the first frame).
  function frameIndexAt(role, t) {
    const fr = st.frames[role];
    let lo = 0, hi = fr.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (fr[mid] <= t) lo = mid + 1; else hi = mid;
    }
    return lo - 1;
  }

  // The frame nearest t (t itself without frames): where G puts a predicted time.
  function nearestFrame(role, t) {
    if (!usesFrames(role)) return t;
    const fr = st.frames[role];
    const i = Math.max(frameIndexAt(role, t), 0);
    return i + 1 < fr.length && fr[i + 1] - t < t - fr[i] ? fr[i + 1] : fr[i];
  }

  const usesFrames = (role) =>
    st.frames[role].length > 0 && st.source[role] !== "events";

  const nextId = (rows) => Pairing.nextId(rows);

  function setStatus(state, text) {
    const el = $("#save-status");
    el.dataset.state = state;
    el.textContent = text;
  }

  function banner(kind, text) {
    const el = $("#banner");
    el.title = "";
    if (!text) { el.hidden = true; el.textContent = ""; return; }
    el.dataset.kind = kind;
    el.textContent = text;
    el.hidden = false;
  }

  // The format's messages, in the annotator's words (the original stays in the tooltip).
  function plain(msg) {
    if (!msg) return msg;
    let m;
    if ((m = /landmark '([^']+)'\)?.*is not after the previous landmark '([^']+)'/.exec(msg)) ||
        /is not after the previous landmark '([^']+)'/.test(msg)) {
      const prev = /previous landmark '([^']+)'/.exec(msg)[1];
      return `a landmark (${prev}) is already on this frame: step to another frame, or delete ${prev} first`;
    }
    if ((m = /landmark id '([^']+)' is duplicated/.exec(msg))) {
      return `the id ${m[1]} is already taken by another landmark: choose another`;
    }
    if ((m = /landmark id '([^']*)' is not valid/.exec(msg))) {
      return `"${m[1]}" cannot be a landmark id: use up to 64 letters, digits and _ . : -`;
    }
    if (/is outside/.test(msg)) return "that time is outside the recording";
    if (/overlaps or precedes/.test(msg)) return "this stop overlaps the one before it: end that one first";
    if (/ends before it starts/.test(msg)) return "a stop must end after it starts";
    return msg;
  }

  // --- saving ---------------------------------------------------------------------

  function change(mutate) {
    const before = current();
    const next = clone(before);
    mutate(next);
    next.query.sort(byTime);
    next.reference.sort(byTime);
    st.undo.push(step_(before));
    st.redo = [];
    st.desired = next;
    renderAll();
    flush();
  }

  // Back to an undo step: its rows, and its file details where they differ from now (a
  // step kept before the details were undoable has none: they stay as they are).
  function restoreStep(entry) {
    st.desired = clone(entry);
    if (entry.meta) {
      for (const role of ROLES) {
        const now = metaOf(role);
        const was = entry.meta[role] || {};
        const diff = {};
        for (const key of ["traverse", "annotator"]) {
          if ((was[key] || "") !== (now[key] || "")) diff[key] = was[key] || "";
        }
        const stops = was.stationary === undefined ? now.stationary : was.stationary;
        if (JSON.stringify(stops) !== JSON.stringify(now.stationary)) diff.stationary = stops;
        if (Object.keys(diff).length) {
          st.metaDesired = st.metaDesired || {};
          st.metaDesired[role] = Object.assign({}, st.metaDesired[role] || {}, diff);
        }
      }
    }
    st.pick = undefined;
    renderAll();
    renderMeta();
    for (const r of ROLES) drawTimeline(r);
    flush();
  }

  function undo() {
    if (!st.undo.length) { banner("info", "Nothing to undo."); return; }
    st.redo.push(step_(current()));
    restoreStep(st.undo.pop());
  }

  function redo() {
    if (!st.redo.length) { banner("info", "Nothing to redo."); return; }
    st.undo.push(step_(current()));
    restoreStep(st.redo.pop());
  }

  // Undo and redo survive a reload: kept with the revision they lead from, and used only
  // when the files are still at that revision (nothing else changed them meanwhile).
  const UNDO_KEPT = 200;
  function keepHistory() {
    try {
      localStorage.setItem(storageKey() + ":history", JSON.stringify({
        revision: st.saved.revision, undo: st.undo.slice(-UNDO_KEPT), redo: st.redo.slice(-UNDO_KEPT),
      }));
    } catch (err) { /* storage disabled or full: the history lasts until a reload */ }
  }

  function restoreHistory() {
    try {
      const kept = JSON.parse(localStorage.getItem(storageKey() + ":history") || "null");
      if (kept && kept.revision === st.saved.revision) {
        st.undo = kept.undo || [];
        st.redo = kept.redo || [];
      }
    } catch (err) { /* a damaged history is dropped */ }
  }

  async function flush() {
    if (st.saving || (!st.desired && !st.metaDesired)) return;
    st.saving = true;
    const sentRows = !!st.desired;
    const sending = st.desired || current();
    const sendingMeta = st.metaDesired;
    setStatus("saving", "saving…");
    let retry = false;
    try {
      const res = await api("/api/landmarks", {
        method: "PUT",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({
          base_revision: st.saved.revision,
          query: sending.query,
          reference: sending.reference,
          meta: sendingMeta || undefined,
        }),
      });
      const body = await res.json();
      if (res.ok) {
        st.saved = body;
        if (st.desired === sending) st.desired = null;
        if (st.metaDesired === sendingMeta) st.metaDesired = null;
        keepHistory();
        banner(null, "");
      } else if (res.status === 409) {
        st.saved = body.current;
        st.desired = null;
        st.metaDesired = null;
        st.undo = [];
        st.redo = [];
        keepHistory();
        banner("error", "Not saved: " + plain(body.error));
      } else {
        if (st.desired === sending) st.desired = null;
        if (st.metaDesired === sendingMeta) st.metaDesired = null;
        if (sentRows || sendingMeta) st.undo.pop();
        banner("error", "Not saved: " + plain(body.error));
        $("#banner").title = body.error;
      }
    } catch (err) {
      retry = true;
      banner("error", `Cannot reach the server (${err.message}); the change is kept in this tab ` +
        "and sent again when the server answers.");
    } finally {
      st.saving = false;
    }
    renderAll();
    if (retry) setTimeout(flush, 2000);
    else if (st.desired || st.metaDesired) flush();
  }

  function statusFromState() {
    if (st.saving) return;
    if (st.desired || st.metaDesired) { setStatus("unsaved", "unsaved"); return; }
    const b = $("#banner");
    if (!b.hidden && b.dataset.kind === "error" && b.textContent.startsWith("Not saved")) {
      const conflict = b.textContent.includes("another tab") || b.textContent.includes("on disk");
      setStatus(conflict ? "conflict" : "error",
        `${conflict ? "conflict" : "refused"} · showing revision ${st.saved.revision}`);
      return;
    }
    const errors = pairProblems().filter((p) => p.severity === "error").length;
    if (errors) {
      // Saved, but not usable yet: never the green badge while `gt check` would refuse.
      setStatus("invalid", `saved · revision ${st.saved.revision} · ${errors} ` +
        `error${errors > 1 ? "s" : ""}: gt check refuses these files`);
      return;
    }
    setStatus("saved", `saved · revision ${st.saved.revision}`);
  }

  async function refreshFromServer() {
    if (st.desired || st.saving || !st.saved) return;
    try {
      const snap = await getJson("/api/landmarks");
      if (snap.revision !== st.saved.revision) {
        st.saved = snap;
        st.undo = [];
        st.redo = [];
        banner("info", `Landmarks updated from another tab (revision ${snap.revision}).`);
        renderAll();
      }
    } catch (err) { /* the next save reports it */ }
  }

  // --- marking --------------------------------------------------------------------

  // What M would do now: the choice the pairing line shows, computed on the rows the mark
  // is added to, so what is shown is what is saved.
  function pairingNow() {
    const role = st.active;
    return Pairing.choose(current(), role, shownTime(role), st.pick);
  }

  function mark() {
    const choice = pairingNow();
    const other = current()[choice.other].find((r) => r.id === choice.id);
    change((rows) => {
      rows[choice.role].push({
        id: choice.id, t_us: choice.t_us, label: other ? other.label || "" : "", note: "",
      });
    });
    st.pick = undefined;
    select(choice.id);
    // After G led from the query to the reference, the mark there completes the pair:
    // back to the query for the next landmark.
    if (st.returnTo && st.returnTo !== choice.role && other) {
      setActive(st.returnTo);
      remember();
    }
    st.returnTo = null;
    renderAll();
  }

  // G: the reference to the interpolated match, or to the prediction beyond the pairs,
  // and the reference is where the keys act (M there pairs and comes back).
  async function goToMatch() {
    stopPlaying();
    const m = await requestMatch();
    const t = goTime(m);
    if (st.active === "query") {
      st.returnTo = "query";
      // From a query landmark not paired yet (marked while playing): M in the reference
      // pairs that one, whatever the nearest candidate is.
      const rows = current();
      const here = rows.query.find((r) => r.t_us === shownTime("query"));
      if (here && !rows.reference.some((r) => r.id === here.id)) st.pick = here.id;
    }
    setActive("reference");
    if (t === null || t === undefined) {
      // Still to the reference (M there comes back), but where it was: nothing to go by.
      banner("info", "No prediction yet: find this landmark in the reference by hand; once " +
        "it is marked in both, G finds the next ones (mark the first and the last landmark first).");
    } else {
      moveTo("reference", nearestFrame("reference", t));
    }
    remember();
    document.body.dataset.went = String(Number(document.body.dataset.went || 0) + 1);
  }

  // Enter, the next step of a landmark in one key.  In the query: a frame without a
  // landmark is marked (as M) and the reference goes to its match (as G); an unpaired
  // landmark goes there at once; from a paired one, the next unpaired landmark (the first
  // one when none follows) and its match.  In the reference: M.
  async function goOn() {
    if (st.active !== "query") { mark(); return; }
    stopPlaying();
    const rows = current();
    const paired = (id) => rows.reference.some((r) => r.id === id);
    const tq = shownTime("query");
    const here = rows.query.find((r) => r.t_us === tq);
    if (!here) {
      mark();
      if (current().reference.some((r) => r.id === st.selected)) return;  // M paired it
    } else if (paired(here.id)) {
      const todo = rows.query.filter((r) => !paired(r.id));
      const next = todo.find((r) => r.t_us > tq) || todo[0];
      if (!next) {
        banner("info", "Every landmark of the query is paired: step to the next one and press Enter.");
        return;
      }
      select(next.id);
      moveTo("query", next.t_us);
      renderRows();
    }
    await goToMatch();
  }

  // Where G (and A) put the reference: the frame most like the query's near the match or
  // the prediction when the server found one, else the match, else the prediction.
  function goTime(m) {
    if (!m) return null;
    for (const t of [m.go_t_us, m.reference_t_us, m.predicted_t_us]) {
      if (t !== null && t !== undefined) return t;
    }
    return null;
  }

  // A: accept the match shown under the images.  In the query it marks the landmark here
  // (or takes the one already marked here) and marks the reference at the match, one
  // change, one undo; the keys stay on the query for the next landmark.  In the reference
  // it is M.
  async function accept() {
    if (st.active !== "query") { mark(); return; }
    stopPlaying();
    const tq = shownTime("query");
    let m = st.match;
    if (!m || m.query_t_us !== tq) m = await requestMatch();
    const t = goTime(m);
    if (!m || m.query_t_us !== tq || t === null) {
      banner("info", "No match to accept yet: press G and mark the reference by hand (M).");
      return;
    }
    const tr = nearestFrame("reference", t);
    const rows = current();
    const here = rows.query.find((r) => r.t_us === tq);
    if (here && rows.reference.some((r) => r.id === here.id)) {
      banner("info", `${here.id} is marked in both traverses already (Z undoes it).`);
      return;
    }
    let id = here ? here.id : null;
    change((next) => {
      if (!id) {
        const choice = Pairing.choose(next, "query", tq, st.pick);
        id = choice.id;
        next.query.push({ id, t_us: tq, label: "", note: "" });
      }
      const label = (next.query.find((r) => r.id === id) || {}).label || "";
      next.reference.push({ id, t_us: tr, label, note: "" });
    });
    st.pick = undefined;
    st.returnTo = null;
    select(id);
    moveTo("reference", tr, { noSync: true });
    renderAll();
  }

  // N: the next pairing choice (Shift+N the previous one).
  function cyclePick(step) {
    const choice = pairingNow();
    if (!choice.candidates.length) {
      banner("info", `The ${OTHER[choice.role]} has no landmark that the ${choice.role} lacks: ` +
        "M starts a new one.");
      return;
    }
    st.pick = Pairing.cycle(choice, step);
    if (st.pick !== null) select(st.pick);
    renderRows();
    renderPairing();
    for (const r of ROLES) drawTimeline(r);
  }

  function select(id) {
    st.selected = id;
    remember();
  }

  function pair() {
    let id = null;
    change((rows) => {
      id = nextId(rows);
      for (const role of ROLES) {
        rows[role].push({ id, t_us: shownTime(role), label: "", note: "" });
      }
    });
    st.pick = undefined;
    select(id);
    renderAll();
  }

  // R or a double click: the id cell becomes a text field; Enter renames, Escape keeps it.
  function startRename(id) {
    const td = $(`#landmark-rows tr[data-id="${CSS.escape(id)}"] td.id`);
    if (!td) return;
    const input = document.createElement("input");
    input.type = "text";
    input.className = "id-edit";
    input.value = id;
    input.dataset.idFor = id;
    let done = false;
    input.addEventListener("keydown", (e) => { if (e.key === "Escape") { done = true; renderRows(); } });
    input.addEventListener("change", () => { if (!done) { done = true; renameLandmark(id, input.value.trim()); } });
    td.textContent = "";
    td.append(input);
    input.focus();
    input.select();
  }

  function renameLandmark(id, to) {
    if (!to || to === id) { renderRows(); return; }
    const rows = current();
    if (ROLES.some((r) => rows[r].some((x) => x.id === to))) {
      banner("error", `The id ${to} is already taken by another landmark: choose another.`);
      renderRows();
      return;
    }
    if (!/^[A-Za-z0-9_.:-]{1,64}$/.test(to)) {
      banner("error", `"${to}" cannot be a landmark id: use up to 64 letters, digits and _ . : -`);
      renderRows();
      return;
    }
    change((next) => { for (const r of ROLES) for (const x of next[r]) if (x.id === id) x.id = to; });
    if (st.selected === id) select(to);
    banner(null, "");
    renderRows();
  }

  function removeLandmark(id, role) {
    change((rows) => {
      for (const r of role ? [role] : ROLES) rows[r] = rows[r].filter((x) => x.id !== id);
    });
    if (!role && st.selected === id) select(null);
  }

  function setLabel(id, label, field) {
    if (!st.desired) { st.undo.push(step_(current())); st.redo = []; }
    const next = clone(current());
    for (const role of ROLES) {
      for (const r of next[role]) if (r.id === id) r[field || "label"] = label;
    }
    st.desired = next;
    statusFromState();
    clearTimeout(st.labelTimer);
    st.labelTimer = setTimeout(flush, LABEL_SAVE_MS);
  }

  // The time a mark records: the shown frame's timestamp, so marks sit on real frames.
  function shownTime(role) {
    if (usesFrames(role)) {
      const i = Math.max(frameIndexAt(role, st.t[role]), 0);
      return st.frames[role][i];
    }
    return st.t[role];
  }

  // --- moving ---------------------------------------------------------------------

  function moveTo(role, t, opts) {
    const before = st.t[role];
    st.t[role] = clampT(role, t);
    const delta = st.t[role] - before;
    const s = info(role);
    st.view[role] = Timeline.follow(viewOf(role), st.t[role], s.start_us, Math.max(s.end_us, s.start_us + 1));
    viewer(role).dataset.tUs = String(st.t[role]);  // the current time, for scripts and tests
    renderThumbs(role);
    requestImage(role);
    drawTimeline(role);
    renderTimes(role);
    if (role === st.active) renderPairing();
    remember();
    if (role === "query") {
      requestMatch().then((m) => {
        if (st.sync && !(opts && opts.noSync)) {
          if (m && m.reference_t_us !== null) moveTo("reference", m.reference_t_us);
          else if (delta) moveTo("reference", st.t.reference + delta);
        }
      });
    }
  }

  function step(role, dir) {
    if (usesFrames(role)) {
      const fr = st.frames[role];
      const i = frameIndexAt(role, st.t[role]);
      const j = Math.min(Math.max(i < 0 ? Math.max(dir - 1, 0) : i + dir, 0), fr.length - 1);
      moveTo(role, fr[j]);
    } else {
      moveTo(role, st.t[role] + dir * st.setup.step_us);
    }
  }

  function jump(role, deltaUs) {
    let t = st.t[role] + deltaUs;
    if (usesFrames(role)) {
      const i = Math.max(frameIndexAt(role, clampT(role, t)), 0);
      t = st.frames[role][i];
    }
    moveTo(role, t);
  }

  function jumpToLandmark(dir) {
    const role = st.active;
    const rows = current()[role];
    const t = shownTime(role);
    const cand = dir > 0 ? rows.find((r) => r.t_us > t) : rows.slice().reverse().find((r) => r.t_us < t);
    if (cand) { select(cand.id); moveTo(role, cand.t_us); renderRows(); }
  }

  function setActive(role) {
    st.active = role;
    document.body.dataset.active = role;
    for (const r of ROLES) viewer(r).classList.toggle("active", r === role);
    renderPairing();
  }

  function storageKey() {
    return `evpr-annotate:${info("query").name}:${info("reference").name}`;
  }

  function remember() {
    try {
      localStorage.setItem(storageKey(),
        JSON.stringify({ t: st.t, active: st.active, selected: st.selected }));
    } catch (err) { /* storage disabled: positions are not kept */ }
  }

  // --- images ---------------------------------------------------------------------

  const imgState = {};

  function pipeline(name, img, onMeta) {
    imgState[name] = { busy: false, want: null, url: null, img, onMeta };
  }

  function wantImage(name, role, t) {
    const s = imgState[name];
    s.want = { role, t };
    pump(name);
  }

  async function pump(name) {
    const s = imgState[name];
    if (s.busy || !s.want) return;
    const { role, t } = s.want;
    s.want = null;
    s.busy = true;
    try {
      const q = new URLSearchParams({
        traverse: role, t_us: String(t), source: st.source[role], stretch: st.stretch ? "1" : "0",
      });
      const res = await api(`/api/image?${q}`);
      if (res.ok) {
        const blob = await res.blob();
        const url = URL.createObjectURL(blob);
        s.img.src = url;
        if (s.url) URL.revokeObjectURL(s.url);
        s.url = url;
        s.img.dataset.tUs = res.headers.get("X-Evpr-T-Us");
        s.img.dataset.source = res.headers.get("X-Evpr-Source");
        s.onMeta({
          source: res.headers.get("X-Evpr-Source"),
          t: Number(res.headers.get("X-Evpr-T-Us")),
          events: Number(res.headers.get("X-Evpr-Events")),
          index: Number(res.headers.get("X-Evpr-Frame-Index")),
        });
      } else {
        const body = await res.json();
        s.onMeta({ error: body.error });
      }
    } catch (err) {
      s.onMeta({ error: err.message });
    } finally {
      s.busy = false;
      pump(name);
    }
  }

  function requestImage(role) { wantImage(role, role, st.t[role]); }

  function showMeta(role, m) {
    const el = $(".status .detail", viewer(role));
    if (m.error) { el.textContent = m.error; return; }
    if (m.source === "frame") {
      el.textContent = `frame ${m.index + 1} / ${st.frames[role].length}`;
    } else {
      const ms = info(role).window_us / 1000;
      el.textContent = `${m.events.toLocaleString()} events in ${ms} ms`;
    }
  }

  // --- the match preview ----------------------------------------------------------

  let matchBusy = false;
  let matchWant = false;
  let matchWaiters = [];

  function requestMatch() {
    return new Promise((resolve) => {
      matchWaiters.push(resolve);
      matchWant = true;
      pumpMatch();
    });
  }

  async function pumpMatch() {
    if (matchBusy || !matchWant) return;
    matchWant = false;
    matchBusy = true;
    const waiters = matchWaiters;
    matchWaiters = [];
    let m = null;
    try {
      m = await getJson(`/api/match?t_us=${shownTime("query")}`);
    } catch (err) {
      m = { reference_t_us: null, reason: err.message };
    }
    st.match = m;
    renderPreview();
    drawTimeline("reference");
    matchBusy = false;
    for (const w of waiters) w(m);
    pumpMatch();
  }

  function renderPreview() {
    const m = st.match;
    const text = $("#preview-text");
    text.textContent = "";
    const img = $("#preview-img");
    const has = (v) => v !== null && v !== undefined;
    if (!m || (!has(m.reference_t_us) && !has(m.predicted_t_us))) {
      text.textContent = m ? (m.reason || "—") : "—";
      $("#preview").dataset.queryTUs = m ? String(m.query_t_us) : "";
      $("#preview").dataset.goTUs = "";
      img.removeAttribute("src");
      img.dataset.tUs = "";
      return;
    }
    const strong = document.createElement("strong");
    const go = goTime(m);
    const box = $("#preview");
    box.dataset.queryTUs = String(m.query_t_us);
    box.dataset.goTUs = String(nearestFrame("reference", go));
    const looks = m.snapped ? ` The frame most like the query's is at ${fmt("reference", go)}: A accepts it.` : "";
    if (has(m.reference_t_us)) {
      strong.textContent = `query ${fmt("query", m.query_t_us)} → reference ${fmt("reference", m.reference_t_us)}`;
      const pm = m.uncertainty_us ? ` (± ${(m.uncertainty_us / 1e6).toFixed(1)} s)` : "";
      text.append(strong, `${pm} between ${m.from_id} and ${m.to_id}; G moves the reference there.${looks}`);
      wantImage("preview", "reference", go);
      return;
    }
    const sigma = (m.uncertainty_us / 1e6).toFixed(1);
    strong.textContent = `query ${fmt("query", m.query_t_us)} → reference ≈ ` +
      `${fmt("reference", m.predicted_t_us)} ± ${sigma} s`;
    const how = m.method === "gps" ? "from GPS"
      : `extrapolated from ${m.anchor_id}, stops left out`;
    text.append(strong, ` (predicted ${how}; ${m.reason}). G goes there.${looks}`);
    text.dataset.predicted = String(m.predicted_t_us);
    wantImage("preview", "reference", go);
  }

  // --- drawing --------------------------------------------------------------------

  function viewOf(role) {
    const s = info(role);
    if (!st.view[role]) st.view[role] = [s.start_us, Math.max(s.end_us, s.start_us + 1)];
    return st.view[role];
  }

  function drawTimeline(role) {
    const canvas = $("canvas.timeline", viewer(role));
    const tl = st.timeline[role];
    if (!tl) return;
    const rows = current();
    const otherIds = new Set(rows[OTHER[role]].map((r) => r.id));
    const found = problemsByRow();
    const marks = rows[role].map((r) => {
      const bad = (found.get(r.id) || []).some((p) => p.severity === "error");
      return { t_us: r.t_us, id: r.id, width: r.id === st.selected ? 3 : 1.5,
        color: bad ? "#ff6b6b" : otherIds.has(r.id) ? "#42c77a" : "#f0a030" };
    });
    const m = st.match;
    const ref = role === "reference" && m;
    Timeline.draw(canvas, {
      start_us: tl.start_us, view: viewOf(role), rates: tl.rates_hz, bin_us: tl.bin_us,
      stationary: stopsOf(role), marks, cursor: st.t[role],
      match_us: ref && m.reference_t_us !== null ? m.reference_t_us : null,
      prediction: ref && m.reference_t_us === null && m.predicted_t_us !== null &&
        m.predicted_t_us !== undefined ? { t_us: m.predicted_t_us, sigma_us: m.uncertainty_us } : null,
    });
    const z = $(".zoom", viewer(role));
    if (z) {
      const s = info(role);
      const v = viewOf(role);
      const f = (s.end_us - s.start_us) / Math.max(v[1] - v[0], 1);
      z.textContent = f > 1.05 ? `timeline ×${f.toFixed(f < 10 ? 1 : 0)}` : "";
    }
  }

  function zoomTimeline(role, factor, at) {
    const s = info(role);
    st.view[role] = Timeline.zoom(viewOf(role), factor, at === undefined ? st.t[role] : at,
      s.start_us, Math.max(s.end_us, s.start_us + 1), 200000);
    drawTimeline(role);
  }

  function renderTimes(role) {
    const s = info(role);
    $(".status .time", viewer(role)).textContent =
      `${fmt(role, st.t[role])} of ${((s.end_us - s.start_us) / 1e6).toFixed(3)} s`;
  }

  function cellFor(id, role, row) {
    const td = document.createElement("td");
    td.className = "time";
    if (!row) {
      const span = document.createElement("span");
      span.className = "missing";
      span.textContent = "not marked";
      td.append(span);
      return td;
    }
    const go = document.createElement("button");
    go.type = "button";
    go.className = "go";
    go.textContent = fmt(role, row.t_us);
    go.title = `show the ${role} at this landmark`;
    go.addEventListener("click", () => { select(id); setActive(role); moveTo(role, row.t_us, { noSync: true }); renderRows(); });
    const un = document.createElement("button");
    un.type = "button";
    un.className = "unmark";
    un.textContent = "×";
    un.title = `remove this landmark from the ${role} only`;
    un.addEventListener("click", (e) => { e.stopPropagation(); removeLandmark(id, role); });
    td.append(go, un);
    return td;
  }

  function renderRows() {
    const rows = current();
    const ids = new Map();
    for (const role of ROLES) {
      for (const r of rows[role]) {
        if (!ids.has(r.id)) ids.set(r.id, { id: r.id, query: null, reference: null });
        ids.get(r.id)[role] = r;
      }
    }
    const list = [...ids.values()].sort((a, b) => {
      const ta = a.query ? rel("query", a.query.t_us) : rel("reference", a.reference.t_us);
      const tb = b.query ? rel("query", b.query.t_us) : rel("reference", b.reference.t_us);
      return ta - tb;
    });
    const tbody = $("#landmark-rows");
    const ae = document.activeElement;
    const focused = ae && ae.dataset ? ae.dataset.labelFor : undefined;
    const focusedNote = ae && ae.dataset ? ae.dataset.noteFor : undefined;
    const hits = searchMatches();
    const found = problemsByRow();
    tbody.textContent = "";
    let paired = 0;
    for (const item of list) {
      const tr = document.createElement("tr");
      tr.dataset.id = item.id;
      const isPaired = item.query && item.reference;
      if (isPaired) paired++;
      const mine = found.get(item.id) || [];
      const errors = mine.filter((p) => p.severity === "error");
      const warnings = mine.filter((p) => p.severity !== "error");
      tr.className = (isPaired ? "paired" : "pending") + (item.id === st.selected ? " selected" : "") +
        (errors.length ? " error" : "");
      // A click on the row chooses it for the next mark (its buttons and label do their own).
      tr.addEventListener("click", (e) => {
        if (e.target.closest("input, td.del, .unmark")) return;
        st.pick = item.id;
        select(item.id);
        renderRows();
        for (const r of ROLES) drawTimeline(r);
      });
      const tdId = document.createElement("td");
      tdId.className = "id";
      tdId.textContent = item.id;
      tdId.title = "double-click (or R) to rename";
      tdId.addEventListener("dblclick", () => startRename(item.id));
      // On a row marked in one traverse only the one warning is that it is unpaired,
      // which "not marked" says already; paired rows get the others (speed ratio).
      if (warnings.length && isPaired) {
        const w = document.createElement("span");
        w.className = "warn";
        w.textContent = " !";
        w.title = warnings.map((p) => `${p.severity}: ${p.text}`).join("\n");
        tdId.append(w);
      }
      tr.append(tdId, cellFor(item.id, "query", item.query), cellFor(item.id, "reference", item.reference));
      const tdLabel = document.createElement("td");
      tdLabel.className = "label";
      const input = document.createElement("input");
      input.type = "text";
      input.dataset.labelFor = item.id;
      input.value = (item.query || item.reference).label || "";
      input.placeholder = "label";
      input.addEventListener("focus", () => { st.selected = item.id; tr.classList.add("selected"); });
      input.addEventListener("input", () => setLabel(item.id, input.value));
      input.addEventListener("change", () => { clearTimeout(st.labelTimer); flush(); });
      const note = document.createElement("input");
      note.type = "text";
      note.className = "note";
      note.dataset.noteFor = item.id;
      note.value = (item.query || item.reference).note || "";
      note.placeholder = "note";
      note.addEventListener("focus", () => { st.selected = item.id; tr.classList.add("selected"); });
      note.addEventListener("input", () => setLabel(item.id, note.value, "note"));
      note.addEventListener("change", () => { clearTimeout(st.labelTimer); flush(); });
      tdLabel.append(input, note);
      const tdDel = document.createElement("td");
      tdDel.className = "del";
      const del = document.createElement("button");
      del.type = "button";
      del.textContent = "delete";
      del.title = "remove this landmark from both traverses";
      del.addEventListener("click", (e) => { e.stopPropagation(); removeLandmark(item.id, null); });
      tdDel.append(del);
      tr.append(tdLabel, tdDel);
      tbody.append(tr);
      // The error under each row it concerns, worded as `gt check` words it.
      for (const p of errors) {
        const ptr = document.createElement("tr");
        ptr.className = "problem error";
        ptr.dataset.problemFor = item.id;
        const td = document.createElement("td");
        td.colSpan = 5;
        const said = plain(p.message);
        td.textContent = `${p.severity}: ${said !== p.message ? said : p.text}`;
        td.title = p.text;
        ptr.append(td);
        tbody.append(ptr);
      }
      if (focused === item.id) { input.focus(); input.setSelectionRange(input.value.length, input.value.length); }
      if (focusedNote === item.id) { note.focus(); note.setSelectionRange(note.value.length, note.value.length); }
      if (hits && !hits.has(item.id)) tr.hidden = true;
    }
    $("#counts").textContent = `${list.length} · ${paired} paired`;
    // Problems of the pair as a whole (no row to show them on).
    const loose = $("#pair-problems");
    loose.textContent = "";
    for (const p of pairProblems()) {
      if (p.landmark_id !== null || p.severity !== "error") continue;
      const li = document.createElement("li");
      li.textContent = `${p.severity}: ${p.text}`;
      loose.append(li);
    }
    renderPairing();
  }

  // What `gt check` finds in the saved pair: the server runs its checks on every save and
  // sends them with the landmarks.
  const pairProblems = () => (st.saved && st.saved.problems) || [];

  function problemsByRow() {
    const out = new Map();
    for (const p of pairProblems()) {
      for (const id of [p.landmark_id, ...(p.related_ids || [])]) {
        if (id === null || id === undefined) continue;
        if (!out.has(id)) out.set(id, []);
        out.get(id).push(p);
      }
    }
    return out;
  }

  // The pairing line: before M is pressed, which id the mark will take.
  function renderPairing() {
    if (!st.saved) return;
    const choice = pairingNow();
    const names = { query: "query", reference: "reference" };
    const { text, warning, hint } = Pairing.describe(choice, names);
    const el = $("#pairing");
    el.dataset.id = choice.id;
    el.dataset.how = choice.how;
    el.dataset.state = warning ? "error" : "ok";
    el.textContent = text;
    if (warning) {
      const w = document.createElement("strong");
      w.textContent = ` — ${warning}`;
      el.append(w);
    }
    el.append(hint);
    for (const tr of document.querySelectorAll("#landmark-rows tr[data-id]")) {
      tr.classList.toggle("next-pair", !choice.isNew && tr.dataset.id === choice.id);
    }
  }

  function renderAll() {
    if (!st.saved) return;
    renderRows();
    renderStops();
    renderMeta();
    for (const role of ROLES) { drawTimeline(role); renderTimes(role); }
    statusFromState();
    requestMatch();
  }

  // --- input ----------------------------------------------------------------------

  const NOT_TEXT = new Set(["checkbox", "radio", "button", "submit", "reset", "range", "color", "file"]);

  // Whether keys typed into `el` are text: a text input, a textarea, a select or anything
  // editable.  Those keys are never commands.
  function isTextField(el) {
    if (!el || el.nodeType !== 1) return false;
    if (el.isContentEditable || el.closest("textarea, select")) return true;
    return el.tagName === "INPUT" && !NOT_TEXT.has((el.type || "text").toLowerCase());
  }

  // L: the label of the selected landmark, else of the one nearest the cursor, so that
  // what is typed next goes into a text field even when nothing was selected (a reload).
  function editLabel(kind) {
    const rows = current();
    const role = st.active;
    const all = ROLES.flatMap((r) => rows[r]);
    let id = st.selected && all.some((r) => r.id === st.selected) ? st.selected : null;
    if (id === null) {
      const pool = rows[role].length ? rows[role] : rows[OTHER[role]];
      const t = st.t[pool === rows[role] ? role : OTHER[role]];
      let best = null;
      for (const r of pool) if (best === null || Math.abs(r.t_us - t) < Math.abs(best.t_us - t)) best = r;
      if (best) { id = best.id; select(id); renderRows(); }
    }
    if (id && kind === "id") { startRename(id); return; }
    const attr = kind === "note" ? "data-note-for" : "data-label-for";
    const input = id && $(`input[${attr}="${CSS.escape(id)}"]`);
    if (input) { input.focus(); return; }
    banner("info", "No landmark to label yet: mark one first (M).");
  }

  function onKey(e) {
    const target = e.target;
    if (e.isComposing) return;
    if (isTextField(target)) {
      if (target.id === "search" && e.key === "Enter") { goToSearch(); target.blur(); e.preventDefault(); return; }
      if (e.key === "Enter" || e.key === "Escape") { target.blur(); e.preventDefault(); }
      return;
    }
    if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "z") {
      if (e.shiftKey) redo(); else undo();
      e.preventDefault(); return;
    }
    if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "y") { redo(); e.preventDefault(); return; }
    const arrow = e.key === "ArrowLeft" || e.key === "ArrowRight";
    if (e.altKey || ((e.ctrlKey || e.metaKey) && !arrow)) return;
    const role = st.active;
    let handled = true;
    const n = e.ctrlKey || e.metaKey ? 100 : e.shiftKey ? 10 : 1;
    switch (e.key) {
      case "ArrowRight": step(role, +n); break;
      case "ArrowLeft": step(role, -n); break;
      // Half a Shift step: with 1, 10 and 100 every frame within a thumbnail's half
      // second is at most three presses away.
      case "ArrowUp": step(role, +FINE_STEP); break;
      case "ArrowDown": step(role, -FINE_STEP); break;
      case "1": case "2": case "3": case "4": case "5": case "6": case "7": case "8": case "9":
        toThumb(role, Number(e.key) - 1); break;
      case "Enter": goOn(); break;
      case "j": case "J": bySpacing(role, e.shiftKey ? -1 : 1); break;
      case "PageDown": jump(role, BIG_JUMP_US); break;
      case "PageUp": jump(role, -BIG_JUMP_US); break;
      case "Home": moveTo(role, info(role).start_us); break;
      case "End": moveTo(role, info(role).end_us); break;
      case "Tab": stopPlaying(); st.returnTo = null; setActive(OTHER[role]); remember(); break;
      case " ": play(role); break;
      case ",": case "<": changeSpeed(-1); break;
      case ".": case ">": changeSpeed(+1); break;
      // M while playing marks the frame shown and plays on (marking on the fly).
      case "m": case "M": mark(); break;
      case "n": case "N": cyclePick(e.shiftKey ? -1 : 1); break;
      case "Escape":
        if (st.pick === undefined && st.stopStart[role] === null) { handled = false; break; }
        if (st.stopStart[role] !== null) { st.stopStart[role] = null; banner(null, ""); renderStops(); break; }
        st.pick = undefined; renderRows(); for (const r of ROLES) drawTimeline(r);
        break;
      case "p": case "P": pair(); break;
      case "z": case "Z": undo(); break;
      case "y": case "Y": redo(); break;
      case "s": case "S": st.sync = !st.sync; $("#sync").checked = st.sync; break;
      case "g": case "G": goToMatch(); break;
      case "a": case "A": accept(); break;
      case "l": case "L": editLabel("label"); break;
      case "t": case "T": editLabel("note"); break;
      case "r": case "R": editLabel("id"); break;
      case "/": $("#search").focus(); break;
      case "Delete": case "Backspace": if (st.selected) removeLandmark(st.selected, null); break;
      case "[": jumpToLandmark(-1); break;
      case "]": jumpToLandmark(+1); break;
      case "+": case "=": zoomTimeline(role, 1 / 2); break;
      case "-": case "_": zoomTimeline(role, 2); break;
      case "0": st.view[role] = null; drawTimeline(role); break;
      case "x": case "X": setImageZoom(st.imgZoom >= 4 ? 1 : st.imgZoom * 2, 50, 50); break;
      case "h": case "H": st.guide = !st.guide; renderGuide(); break;
      case "k": case "K": markStop(role); break;
      case "v": case "V":
        if (info(role).has_frames && info(role).has_events) {
          st.source[role] = usesFrames(role) ? "events" : "frame";
          requestImage(role);
        }
        break;
      case "c": case "C": st.stretch = !st.stretch; for (const r of ROLES) requestImage(r); break;
      default: handled = false;
    }
    if (handled) e.preventDefault();
  }

  function timelineInput(role) {
    const canvas = $("canvas.timeline", viewer(role));
    let dragging = false;
    const timeAt = (e) => {
      const r = canvas.getBoundingClientRect();
      const v = viewOf(role);
      const u = Math.min(Math.max((e.clientX - r.left) / r.width, 0), 1);
      return v[0] + u * (v[1] - v[0]);
    };
    const at = (e) => {
      let t = timeAt(e);
      if (usesFrames(role)) t = st.frames[role][Math.max(frameIndexAt(role, t), 0)];
      setActive(role);
      moveTo(role, t);
    };
    canvas.addEventListener("mousedown", (e) => { dragging = true; at(e); });
    window.addEventListener("mousemove", (e) => { if (dragging) at(e); });
    window.addEventListener("mouseup", () => { dragging = false; });
    // The wheel zooms the timeline around the pointer.
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      zoomTimeline(role, e.deltaY > 0 ? 1.5 : 1 / 1.5, timeAt(e));
    }, { passive: false });
    viewer(role).addEventListener("mousedown", () => setActive(role));
    // The wheel over the image zooms it around the pointer; a double click resets.
    const frame = $(".frame", viewer(role));
    frame.addEventListener("wheel", (e) => {
      e.preventDefault();
      const r = frame.getBoundingClientRect();
      setImageZoom(st.imgZoom * (e.deltaY > 0 ? 1 / 1.25 : 1.25),
        ((e.clientX - r.left) / r.width) * 100, ((e.clientY - r.top) / r.height) * 100);
    }, { passive: false });
    frame.addEventListener("dblclick", () => setImageZoom(1));
  }

  function setImageZoom(z, ox, oy) {
    st.imgZoom = Math.min(Math.max(z, 1), 8);
    for (const r of ROLES) {
      const img = $(".frame img", viewer(r));
      img.style.transform = st.imgZoom > 1 ? `scale(${st.imgZoom})` : "";
      if (ox !== undefined) img.style.transformOrigin = `${ox}% ${oy}%`;
    }
    $("#zoom-state").textContent = st.imgZoom > 1 ? `image ×${st.imgZoom.toFixed(1)}` : "";
  }

  // --- the rest of the landmark file: traverse, annotator, stops ----------------

  function metaOf(role) {
    const saved = (st.saved && st.saved[`${role}_meta`]) ||
      { traverse: "", annotator: "", stationary: null };
    const want = (st.metaDesired && st.metaDesired[role]) || {};
    return Object.assign({}, saved, want);
  }

  // The stops shown and used: those the file lists, else those detected in the recording.
  function stopsOf(role) {
    const m = metaOf(role);
    if (m.stationary) return m.stationary.map((p) => Object.assign({ source: "file" }, p));
    return (st.timeline[role] && st.timeline[role].detected) || [];
  }

  function setMeta(role, key, value) {
    if (JSON.stringify(metaOf(role)[key] ?? null) === JSON.stringify(value ?? null)) return;
    st.undo.push(step_(current()));  // the details are undone like the landmarks
    st.redo = [];
    st.metaDesired = st.metaDesired || {};
    st.metaDesired[role] = Object.assign({}, st.metaDesired[role] || {}, { [key]: value });
    statusFromState();
    renderStops();
    for (const r of ROLES) drawTimeline(r);
    requestMatch();
  }

  // K: a stop starts here; K again (later) ends it and writes it to the file.
  function markStop(role) {
    const t = shownTime(role);
    const start = st.stopStart[role];
    if (start === null) {
      st.stopStart[role] = t;
      banner("info", `Stop in the ${role} starts at ${fmt(role, t)}: move to where it ends and press K again (Esc cancels).`);
      renderStops();
      return;
    }
    st.stopStart[role] = null;
    const a = Math.min(start, t), b = Math.max(start, t);
    if (b <= a) { banner("error", "A stop must end after it starts: move on, then press K."); return; }
    const list = (metaOf(role).stationary || stopsOf(role)).map((p) =>
      ({ start_us: p.start_us, end_us: p.end_us, note: p.note || "" }));
    list.push({ start_us: a, end_us: b, note: "" });
    list.sort((x, y) => x.start_us - y.start_us);
    banner(null, "");
    setMeta(role, "stationary", list);
    flush();
  }

  function renderStops() {
    for (const role of ROLES) {
      const ul = $(`#stops-${role}`);
      if (!ul) continue;
      const m = metaOf(role);
      const list = stopsOf(role);
      ul.textContent = "";
      for (const [i, p] of list.entries()) {
        const li = document.createElement("li");
        const go = document.createElement("button");
        go.type = "button";
        go.className = "go";
        go.textContent = `${fmt(role, p.start_us)} – ${fmt(role, p.end_us)}`;
        go.addEventListener("click", () => { setActive(role); moveTo(role, p.start_us, { noSync: true }); });
        li.append(go, ` ${p.source === "file" ? "" : "detected"}`);
        if (m.stationary) {
          const del = document.createElement("button");
          del.type = "button";
          del.className = "unmark";
          del.textContent = "×";
          del.title = "remove this stop from the file";
          del.addEventListener("click", () => {
            setMeta(role, "stationary", m.stationary.filter((_p, j) => j !== i));
            flush();
          });
          li.append(del);
        }
        ul.append(li);
      }
      const state = $(`#stops-state-${role}`);
      state.textContent = m.stationary ? `${list.length} in the file`
        : `${list.length} detected, not in the file`;
      if (st.stopStart[role] !== null) state.textContent += ` · stop from ${fmt(role, st.stopStart[role])}…`;
      $(`#confirm-${role}`).hidden = !!m.stationary;
      $(`#redetect-${role}`).hidden = !m.stationary;
    }
  }

  // The text fields show the details as they are (after an undo, a reload, another tab),
  // except the one being typed in.
  function renderMeta() {
    for (const role of ROLES) {
      for (const key of ["traverse", "annotator"]) {
        const input = $(`#${key}-${role}`);
        if (input && input !== document.activeElement) input.value = metaOf(role)[key] || "";
      }
    }
  }

  function metaInputs() {
    for (const role of ROLES) {
      for (const key of ["traverse", "annotator"]) {
        const input = $(`#${key}-${role}`);
        input.value = metaOf(role)[key] || "";
        input.addEventListener("change", () => { setMeta(role, key, input.value.trim()); flush(); });
      }
      $(`#confirm-${role}`).addEventListener("click", () => {
        setMeta(role, "stationary", stopsOf(role).map((p) =>
          ({ start_us: p.start_us, end_us: p.end_us, note: p.note || "" })));
        flush();
      });
      $(`#redetect-${role}`).addEventListener("click", () => { setMeta(role, "stationary", null); flush(); });
      $(`#folder-${role}`).textContent = `${st.setup[`${role}_folder`]}/${st.setup[`${role}_file`]}`;
    }
  }

  function renderGuide() {
    for (const r of ROLES) $(".guide", viewer(r)).hidden = !st.guide;
  }

  // --- the thumbnail strip --------------------------------------------------------

  const THUMBS_SHOWN = 9;

  // The strip: the thumbnail at the cursor in the middle, its neighbours either side.
  // Returns [index of the first shown, index of the one at the cursor].
  function thumbsShown(role) {
    const times = st.thumbs[role];
    let k = 0;
    while (k + 1 < times.length && times[k + 1] <= st.t[role]) k++;
    const first = Math.min(Math.max(k - (THUMBS_SHOWN >> 1), 0), Math.max(times.length - THUMBS_SHOWN, 0));
    return [first, k];
  }

  // The typical spacing of the landmarks of a traverse: the median gap between neighbours,
  // the longest gap left out (with the first and last marked first, it is the stretch
  // still to mark).  Null with fewer than three landmarks.
  function spacing(role) {
    const ts = current()[role].map((r) => r.t_us).sort((a, b) => a - b);
    if (ts.length < 3) return null;
    const gaps = ts.slice(1).map((t, i) => t - ts[i]).sort((a, b) => a - b).slice(0, -1);
    const h = gaps.length >> 1;
    return gaps.length % 2 ? gaps[h] : Math.floor((gaps[h - 1] + gaps[h]) / 2);
  }

  // J: on by the spacing of the landmarks so far, where the next one is likely (Shift+J back).
  function bySpacing(role, dir) {
    const d = spacing(role);
    if (d === null) {
      banner("info", `J jumps by the spacing of the landmarks: mark three in the ${role} first.`);
      return;
    }
    jump(role, dir * d);
  }

  // 1-9: to the thumbnail in that place of the strip, as a click on it does.
  function toThumb(role, place) {
    const times = st.thumbs[role];
    const i = thumbsShown(role)[0] + place;
    if (place >= THUMBS_SHOWN || i >= times.length) return;
    jump(role, times[i] - st.t[role]);
  }

  function renderThumbs(role) {
    const strip = $(".thumbs", viewer(role));
    const times = st.thumbs[role];
    if (!strip || !times.length) return;
    const [first, k] = thumbsShown(role);
    if (strip.dataset.first === String(first) && strip.dataset.here === String(k)) return;
    strip.dataset.first = String(first);
    strip.dataset.here = String(k);
    strip.textContent = "";
    for (let i = first; i < Math.min(first + THUMBS_SHOWN, times.length); i++) {
      const img = document.createElement("img");
      img.alt = `${role} at ${fmt(role, times[i])}`;
      img.title = fmt(role, times[i]);
      img.dataset.tUs = String(times[i]);
      if (i === k) img.className = "here";
      loadThumb(img, role, i);
      img.addEventListener("click", () => { setActive(role); jump(role, times[i] - st.t[role]); });
      strip.append(img);
    }
  }

  const thumbUrls = {};
  async function loadThumb(img, role, i) {
    const key = `${role}:${i}`;
    if (!thumbUrls[key]) {
      thumbUrls[key] = api(`/api/thumb?traverse=${role}&i=${i}`)
        .then((res) => (res.ok ? res.blob() : null))
        .then((b) => (b ? URL.createObjectURL(b) : null))
        .catch(() => null);
    }
    const url = await thumbUrls[key];
    if (url) img.src = url;
  }

  // --- playback -------------------------------------------------------------------

  function play(role) {
    if (st.playing) { stopPlaying(); return; }
    const startWall = performance.now();
    const from = st.t[role];
    const tick = () => {
      if (!st.playing) return;
      const t = from + (performance.now() - startWall) * 1000 * st.playing.speed;
      const end = info(role).end_us;
      if (usesFrames(role)) {
        const fr = st.frames[role];
        moveTo(role, fr[Math.max(frameIndexAt(role, Math.min(t, end)), 0)]);
      } else {
        moveTo(role, Math.min(t, end));
      }
      if (t >= end) { stopPlaying(); return; }
      st.playing.timer = setTimeout(tick, 40);
    };
    st.playing = { role, speed: st.speed, timer: null };
    renderSpeed();
    tick();
  }

  function stopPlaying() {
    if (!st.playing) return;
    clearTimeout(st.playing.timer);
    st.playing = null;
    renderSpeed();
  }

  function changeSpeed(dir) {
    const i = SPEEDS.indexOf(st.speed);
    st.speed = SPEEDS[Math.min(Math.max(i + dir, 0), SPEEDS.length - 1)];
    if (st.playing) { const role = st.playing.role; stopPlaying(); play(role); }
    renderSpeed();
  }

  function renderSpeed() {
    const el = $("#speed");
    el.textContent = `${st.playing ? "▶ playing" : "paused"} · ${st.speed}×`;
    el.dataset.playing = st.playing ? "1" : "0";
  }

  // --- search ---------------------------------------------------------------------

  function searchMatches() {
    const q = $("#search").value.trim().toLowerCase();
    if (!q) return null;
    const rows = current();
    const ids = new Set();
    for (const role of ROLES) {
      for (const r of rows[role]) {
        if (r.id.toLowerCase().includes(q) || (r.label || "").toLowerCase().includes(q) ||
            (r.note || "").toLowerCase().includes(q)) ids.add(r.id);
      }
    }
    return ids;
  }

  function goToSearch() {
    const ids = searchMatches();
    if (!ids || !ids.size) { banner("info", "No landmark has that id, label or note."); return; }
    const role = st.active;
    const rows = current()[role].filter((r) => ids.has(r.id));
    const t = shownTime(role);
    const next = rows.find((r) => r.t_us > t) || rows[0];
    if (next) { select(next.id); moveTo(role, next.t_us); renderRows(); }
    else banner("info", `The landmarks found are not marked in the ${role} yet.`);
  }

  // --- start ----------------------------------------------------------------------

  // The first start indexes the recordings (minutes on long drives) while the server
  // already answers: until the setup comes, show how far the indexing is.
  async function waitForSetup() {
    for (;;) {
      const res = await api("/api/setup");
      const body = await res.json();
      if (res.ok) { document.body.dataset.starting = "0"; return body; }
      if (res.status !== 503 || !body.starting) throw new Error(body.error || res.statusText);
      document.body.dataset.starting = "1";
      const tasks = body.starting.tasks.map((t) => t.fraction === null ? t.what
        : `${t.what}: ${Math.floor(100 * t.fraction)} %`);
      setStatus("loading", "indexing…");
      banner("info", `Indexing the recordings, once (later starts take seconds) — ` +
        `${tasks.join(" · ") || "starting"} (${Math.round(body.starting.elapsed_s)} s so far).`);
      await new Promise((resolve) => setTimeout(resolve, 500));
    }
  }

  async function start() {
    try {
      st.setup = await waitForSetup();
      banner(null, "");
      // Everything at once: on a long drive each answer is a moment, but they add up.
      const all = await Promise.all(ROLES.flatMap((role) => [
        getJson(`/api/frames?traverse=${role}`),
        getJson(`/api/timeline?traverse=${role}`),
        getJson(`/api/thumbs?traverse=${role}`),
      ]).concat([getJson("/api/landmarks")]));
      for (const [k, role] of ROLES.entries()) {
        const [frames, timeline, thumbs] = all.slice(3 * k, 3 * k + 3);
        st.frames[role] = frames.t_us;
        st.timeline[role] = timeline;
        st.thumbs[role] = thumbs.t_us;
        $("h2 .name", viewer(role)).textContent = info(role).name;
        st.t[role] = st.frames[role].length ? st.frames[role][0] : info(role).start_us;
      }
      $("#files").textContent =
        `landmarks → ${st.setup.query_file} · ${st.setup.reference_file}`;
      st.saved = all[all.length - 1];
      restoreHistory();
    } catch (err) {
      setStatus("error", "cannot start");
      banner("error", `Cannot load the workbench: ${err.message}`);
      return;
    }
    try {
      const kept = JSON.parse(localStorage.getItem(storageKey()) || "null");
      if (kept && kept.t) {
        for (const role of ROLES) if (typeof kept.t[role] === "number") st.t[role] = clampT(role, kept.t[role]);
        if (kept.active === "reference") st.active = "reference";
        if (typeof kept.selected === "string") st.selected = kept.selected;
      }
    } catch (err) { /* ignore a damaged stored position */ }
    pipeline("query", $("img", viewer("query")), (m) => showMeta("query", m));
    pipeline("reference", $("img", viewer("reference")), (m) => showMeta("reference", m));
    pipeline("preview", $("#preview-img"), () => {});
    for (const role of ROLES) timelineInput(role);
    metaInputs();
    renderSpeed();
    renderGuide();
    $("#search").addEventListener("input", () => renderRows());
    setActive(st.active);
    document.addEventListener("keydown", onKey);
    $("#sync").addEventListener("change", (e) => { st.sync = e.target.checked; });
    window.addEventListener("resize", () => { for (const r of ROLES) drawTimeline(r); });
    window.addEventListener("focus", refreshFromServer);
    document.addEventListener("visibilitychange", () => { if (!document.hidden) refreshFromServer(); });
    window.addEventListener("beforeunload", (e) => {
      keepHistory();
      if (!st.desired) return;
      // Last chance for a change still in the air: keepalive outlives the page.
      api("/api/landmarks", {
        method: "PUT", keepalive: true,
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ base_revision: st.saved.revision, query: st.desired.query, reference: st.desired.reference }),
      });
      e.preventDefault();
      e.returnValue = "";
    });
    for (const role of ROLES) { requestImage(role); renderThumbs(role); viewer(role).dataset.tUs = String(st.t[role]); }
    renderAll();
    // Read-only views for scripts driving the page (tests, benchmarks).
    window.EvprDebug = { rows: () => clone(current()), thumbs: (role) => st.thumbs[role].slice() };
    document.body.dataset.ready = "1";
  }

  start();
})();
