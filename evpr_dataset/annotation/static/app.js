// evpr-dataset annotate: the page.  Talks only to the server that served it; every API
// request carries the access token in a header, every change is saved at once.
"use strict";

(function () {
  const TOKEN = new URLSearchParams(location.search).get("token") || "";
  const ROLES = ["query", "reference"];
  const OTHER = { query: "reference", reference: "query" };
  const JUMP_US = 1000000;
  const BIG_JUMP_US = 10000000;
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
  };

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
    if (!text) { el.hidden = true; el.textContent = ""; return; }
    el.dataset.kind = kind;
    el.textContent = text;
    el.hidden = false;
  }

  // --- saving ---------------------------------------------------------------------

  function change(mutate) {
    const before = current();
    const next = clone(before);
    mutate(next);
    next.query.sort(byTime);
    next.reference.sort(byTime);
    st.undo.push(clone(before));
    st.desired = next;
    renderAll();
    flush();
  }

  function undo() {
    if (!st.undo.length) { banner("info", "nothing to undo"); return; }
    st.desired = st.undo.pop();
    st.pick = undefined;
    renderAll();
    flush();
  }

  async function flush() {
    if (st.saving || !st.desired) return;
    st.saving = true;
    const sending = st.desired;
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
        }),
      });
      const body = await res.json();
      if (res.ok) {
        st.saved = body;
        if (st.desired === sending) st.desired = null;
        banner(null, "");
      } else if (res.status === 409) {
        st.saved = body.current;
        st.desired = null;
        st.undo = [];
        banner("error", "Not saved: " + body.error);
      } else {
        if (st.desired === sending) st.desired = null;
        st.undo.pop();
        banner("error", "Not saved: " + body.error);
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
    else if (st.desired) flush();
  }

  function statusFromState() {
    if (st.saving) return;
    if (st.desired) { setStatus("unsaved", "unsaved"); return; }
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

  function removeLandmark(id, role) {
    change((rows) => {
      for (const r of role ? [role] : ROLES) rows[r] = rows[r].filter((x) => x.id !== id);
    });
    if (!role && st.selected === id) select(null);
  }

  function setLabel(id, label) {
    if (!st.desired) st.undo.push(clone(current()));
    const next = clone(current());
    for (const role of ROLES) {
      for (const r of next[role]) if (r.id === id) r.label = label;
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
      const j = Math.min(Math.max(i < 0 ? 0 : i + dir, 0), fr.length - 1);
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
    if (!m || m.reference_t_us === null) {
      text.textContent = m ? m.reason : "—";
      img.removeAttribute("src");
      img.dataset.tUs = "";
      return;
    }
    const strong = document.createElement("strong");
    strong.textContent = `query ${fmt("query", m.query_t_us)} → reference ${fmt("reference", m.reference_t_us)}`;
    text.append(strong, ` between ${m.from_id} and ${m.to_id}; G moves the reference there.`);
    wantImage("preview", "reference", m.reference_t_us);
  }

  // --- drawing --------------------------------------------------------------------

  function xOf(role, t, width) {
    const s = info(role);
    const span = Math.max(s.end_us - s.start_us, 1);
    return ((t - s.start_us) / span) * width;
  }

  function drawTimeline(role) {
    const canvas = $("canvas.timeline", viewer(role));
    const tl = st.timeline[role];
    if (!tl) return;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(canvas.clientWidth, 10);
    const h = canvas.clientHeight || 72;
    if (canvas.width !== Math.round(w * dpr)) canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    const g = canvas.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const top = 14;
    const base = h - 2;
    // stationary periods
    g.fillStyle = "rgba(240, 160, 48, 0.22)";
    for (const p of tl.stationary) {
      const x0 = xOf(role, p.start_us, w), x1 = xOf(role, p.end_us, w);
      g.fillRect(x0, 0, Math.max(x1 - x0, 1), h);
    }
    // event rate
    const rates = tl.rates_hz;
    const peak = Math.max(1, ...rates);
    g.fillStyle = "#5b6b86";
    const bw = w / Math.max(rates.length, 1);
    for (let i = 0; i < rates.length; i++) {
      const bh = (rates[i] / peak) * (base - top);
      if (bh > 0) g.fillRect(i * bw, base - bh, Math.max(bw, 1), bh);
    }
    g.fillStyle = "#9aa1ad";
    g.font = "10px sans-serif";
    g.fillText(`${(peak / 1e6).toFixed(2)} Mev/s`, 4, 10);
    // landmarks
    const rows = current();
    const otherIds = new Set(rows[OTHER[role]].map((r) => r.id));
    const found = problemsByRow();
    for (const r of rows[role]) {
      const x = xOf(role, r.t_us, w);
      const bad = (found.get(r.id) || []).some((p) => p.severity === "error");
      g.strokeStyle = bad ? "#ff6b6b" : otherIds.has(r.id) ? "#42c77a" : "#f0a030";
      g.lineWidth = r.id === st.selected ? 3 : 1.5;
      g.beginPath(); g.moveTo(x, top - 2); g.lineTo(x, h); g.stroke();
    }
    // interpolated match on the reference
    if (role === "reference" && st.match && st.match.reference_t_us !== null) {
      const x = xOf(role, st.match.reference_t_us, w);
      g.strokeStyle = "#4da3ff"; g.lineWidth = 2; g.setLineDash([4, 3]);
      g.beginPath(); g.moveTo(x, 0); g.lineTo(x, h); g.stroke();
      g.setLineDash([]);
    }
    // cursor
    const x = xOf(role, st.t[role], w);
    g.strokeStyle = "#ff5a5a"; g.lineWidth = 2;
    g.beginPath(); g.moveTo(x, 0); g.lineTo(x, h); g.stroke();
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
    const focused = document.activeElement && document.activeElement.dataset
      ? document.activeElement.dataset.labelFor : undefined;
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
      tdLabel.append(input);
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
        td.textContent = `${p.severity}: ${p.text}`;
        ptr.append(td);
        tbody.append(ptr);
      }
      if (focused === item.id) { input.focus(); input.setSelectionRange(input.value.length, input.value.length); }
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
  function editLabel() {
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
    const input = id && $(`input[data-label-for="${CSS.escape(id)}"]`);
    if (input) { input.focus(); return; }
    banner("info", "No landmark to label yet: mark one first (M).");
  }

  function onKey(e) {
    const target = e.target;
    if (e.isComposing) return;
    if (isTextField(target)) {
      if (e.key === "Enter" || e.key === "Escape") { target.blur(); e.preventDefault(); }
      return;
    }
    if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "z") { undo(); e.preventDefault(); return; }
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const role = st.active;
    let handled = true;
    switch (e.key) {
      case "ArrowRight": if (e.shiftKey) jump(role, JUMP_US); else step(role, +1); break;
      case "ArrowLeft": if (e.shiftKey) jump(role, -JUMP_US); else step(role, -1); break;
      case "PageDown": jump(role, BIG_JUMP_US); break;
      case "PageUp": jump(role, -BIG_JUMP_US); break;
      case "Home": moveTo(role, info(role).start_us); break;
      case "End": moveTo(role, info(role).end_us); break;
      case "Tab": setActive(OTHER[role]); remember(); break;
      case "m": case "M": mark(); break;
      case "n": case "N": cyclePick(e.shiftKey ? -1 : 1); break;
      case "Escape":
        if (st.pick === undefined) { handled = false; break; }
        st.pick = undefined; renderRows(); for (const r of ROLES) drawTimeline(r);
        break;
      case "p": case "P": pair(); break;
      case "z": case "Z": undo(); break;
      case "s": case "S": st.sync = !st.sync; $("#sync").checked = st.sync; break;
      case "g": case "G":
        if (st.match && st.match.reference_t_us !== null) moveTo("reference", st.match.reference_t_us);
        break;
      case "l": case "L": editLabel(); break;
      case "Delete": case "Backspace": if (st.selected) removeLandmark(st.selected, null); break;
      case "[": jumpToLandmark(-1); break;
      case "]": jumpToLandmark(+1); break;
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
    const at = (e) => {
      const r = canvas.getBoundingClientRect();
      const s = info(role);
      const u = Math.min(Math.max((e.clientX - r.left) / r.width, 0), 1);
      let t = s.start_us + u * (s.end_us - s.start_us);
      if (usesFrames(role)) t = st.frames[role][Math.max(frameIndexAt(role, t), 0)];
      setActive(role);
      moveTo(role, t);
    };
    canvas.addEventListener("mousedown", (e) => { dragging = true; at(e); });
    window.addEventListener("mousemove", (e) => { if (dragging) at(e); });
    window.addEventListener("mouseup", () => { dragging = false; });
    viewer(role).addEventListener("mousedown", () => setActive(role));
  }

  // --- start ----------------------------------------------------------------------

  async function start() {
    try {
      st.setup = await getJson("/api/setup");
      for (const role of ROLES) {
        const [frames, timeline] = await Promise.all([
          getJson(`/api/frames?traverse=${role}`),
          getJson(`/api/timeline?traverse=${role}`),
        ]);
        st.frames[role] = frames.t_us;
        st.timeline[role] = timeline;
        $("h2 .name", viewer(role)).textContent = info(role).name;
        st.t[role] = st.frames[role].length ? st.frames[role][0] : info(role).start_us;
      }
      $("#files").textContent =
        `landmarks → ${st.setup.query_file} · ${st.setup.reference_file}`;
      st.saved = await getJson("/api/landmarks");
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
    setActive(st.active);
    document.addEventListener("keydown", onKey);
    $("#sync").addEventListener("change", (e) => { st.sync = e.target.checked; });
    window.addEventListener("resize", () => { for (const r of ROLES) drawTimeline(r); });
    window.addEventListener("focus", refreshFromServer);
    document.addEventListener("visibilitychange", () => { if (!document.hidden) refreshFromServer(); });
    window.addEventListener("beforeunload", (e) => {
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
    for (const role of ROLES) { requestImage(role); }
    renderAll();
    document.body.dataset.ready = "1";
  }

  start();
})();
