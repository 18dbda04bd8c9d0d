"""A keyboard-only annotator driving the annotation page in Chromium, counting every press.

:class:`KeyboardAnnotator` marks landmarks whose true times it is given, through the
page's keys only, the way the annotation guide describes: the first and the last
landmark first, then the rest front to back.  For each landmark it

1. reaches the landmark's frame in the query, either by stepping (the fewest presses of
   the page's moving keys: ← → with Shift (10) and Ctrl (100), ↑ ↓ (5), PgUp/PgDn,
   Home/End, [ ] (the landmarks marked), J (on by their spacing) and 1-9 (the
   thumbnails of the strip), found by a
   breadth-first search over what each key does in the page) or, with ``play_speed``,
   by playing the query and pressing M as the frame goes by (the page marks the frame
   shown and plays on);
2. when the match the page shows under the images (``#preview``'s frame) is the
   landmark's frame in the reference, presses A, which marks both; otherwise
3. presses Enter (M and G in one; marked while playing: Enter goes to the next unpaired
   landmark and on to the reference when that is the one, else [ ] and Enter): the
   reference goes to the match or, beyond the pairs, to the prediction (snapped to the
   frame most like the query's), and the keys act on it (``enter=False``: M and G);
4. steps the reference to the landmark's frame (the same search), and presses M, which
   pairs the mark and returns to the query.

The search knows where the target is, as an annotator who sees the landmark does; the
count is therefore what the keys cost, not the time spent looking.  Used by
``benchmarks/annotate.py`` (two long drives) and by the browser tests (short ones).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np
import numpy.typing as npt

BIG_JUMP_US = 10_000_000
"""PgUp / PgDn in the page."""
_STEPS = (("ArrowRight", 1), ("Shift+ArrowRight", 10), ("Control+ArrowRight", 100))
_FINE = (("ArrowUp", 5), ("ArrowDown", -5))
"""↑ ↓ in the page: five frames on, back."""
THUMBS_SHOWN = 9
"""The page's thumbnail strip; keys 1-9 go to its thumbnails."""


def poll(page: Any, predicate: str, arg: Any, timeout_ms: int) -> None:
    """Wait until ``predicate(arg)`` (JavaScript) holds in ``page``.

    Polled from here: Playwright polls a predicate given as text with eval inside the
    page, which the page's content security policy forbids (an EvalError now and then
    instead of a wait).
    """
    deadline = time.monotonic() + timeout_ms / 1000
    while not page.evaluate(predicate, arg):
        if time.monotonic() > deadline:
            raise TimeoutError(f"the page never got to: {predicate}")
        time.sleep(0.01)


def spacing(marks: Sequence[int]) -> int | None:
    """J's jump in the page (app.js ``spacing``): the median gap between neighbouring
    landmarks, the longest gap left out; None with fewer than three."""
    ts = sorted(int(m) for m in marks)
    if len(ts) < 3:
        return None
    gaps = sorted(b - a for a, b in pairwise(ts))[:-1]
    h = len(gaps) // 2
    return gaps[h] if len(gaps) % 2 else (gaps[h - 1] + gaps[h]) // 2


@dataclass
class Side:
    """What the annotator knows of one traverse: its frames (or its step without them).

    ``thumbs``: the times of its thumbnails (the strip's keys 1-9 go to them; none: the
    keys are not used).
    """

    start_us: int
    end_us: int
    frames: npt.NDArray[np.int64]
    step_us: int
    thumbs: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))

    def _at(self, t: int) -> int:
        """The page's frame index at ``t``: the last frame at or before it (-1: none)."""
        return int(np.searchsorted(self.frames, t, side="right")) - 1

    def _clamp(self, v: int) -> int:
        return min(max(int(v), self.start_us), self.end_us)

    def _jump(self, t: int) -> int:
        """Where the page's jump to ``t`` lands (app.js ``jump``)."""
        t = self._clamp(t)
        return int(self.frames[max(self._at(t), 0)]) if self.frames.size else t

    def _shown(self, t: int) -> int:
        return int(self.frames[max(self._at(t), 0)]) if self.frames.size else t

    def _step(self, t: int, n: int) -> int:
        """Where ``n`` frames on (back when negative) from ``t`` lands (app.js ``step``)."""
        if not self.frames.size:
            return self._clamp(t + n * self.step_us)
        i = self._at(t)
        j = max(n - 1, 0) if i < 0 else i + n
        return int(self.frames[min(max(j, 0), self.frames.size - 1)])

    def moves(self, t: int, marks: Sequence[int] = ()) -> list[tuple[str, int]]:
        """Each key and where it takes the page from time ``t`` (as app.js moves).

        ``marks``: the landmark times of this traverse ([ ] go to them).
        """
        out: list[tuple[str, int]] = []
        for key, n in _STEPS:
            out.append((key, self._step(t, n)))
            out.append((key.replace("Right", "Left"), self._step(t, -n)))
        out.extend((key, self._step(t, n)) for key, n in _FINE)
        out.append(("PageDown", self._jump(t + BIG_JUMP_US)))
        out.append(("PageUp", self._jump(t - BIG_JUMP_US)))
        out.append(("Home", self.start_us))
        out.append(("End", self.end_us))
        shown = self._shown(t)
        later = [m for m in marks if m > shown]
        earlier = [m for m in marks if m < shown]
        if later:
            out.append(("]", min(later)))
        if earlier:
            out.append(("[", max(earlier)))
        d = spacing(marks)
        if d is not None:
            out.append(("j", self._jump(t + d)))
            out.append(("Shift+J", self._jump(t - d)))
        if self.thumbs.size:
            k = max(int(np.searchsorted(self.thumbs, t, side="right")) - 1, 0)
            first = min(max(k - THUMBS_SHOWN // 2, 0), max(self.thumbs.size - THUMBS_SHOWN, 0))
            for place in range(min(THUMBS_SHOWN, self.thumbs.size - first)):
                out.append((str(place + 1), self._jump(int(self.thumbs[first + place]))))
        return out

    def target(self, t_us: int) -> int:
        """The time the page can show nearest to ``t_us``: its nearest frame (or step)."""
        if self.frames.size:
            j = int(np.searchsorted(self.frames, t_us))
            near = [k for k in (j - 1, j) if 0 <= k < self.frames.size]
            return int(min((int(self.frames[k]) for k in near), key=lambda f: abs(f - t_us)))
        k = round((t_us - self.start_us) / self.step_us)
        return min(self.start_us + k * self.step_us, self.end_us)

    def path(self, start: int, goal: int, marks: Sequence[int] = (),
             limit: int = 400_000) -> list[str]:
        """The fewest keys from ``start`` to ``goal`` (breadth-first over the key moves)."""
        if start == goal:
            return []
        prev: dict[int, tuple[int, str]] = {start: (start, "")}
        todo: deque[int] = deque([start])
        while todo and len(prev) < limit:
            t = todo.popleft()
            for key, u in self.moves(t, marks):
                if u in prev:
                    continue
                prev[u] = (t, key)
                if u == goal:
                    keys: list[str] = []
                    while u != start:
                        u, k = prev[u]
                        keys.append(k)
                    return keys[::-1]
                todo.append(u)
        raise RuntimeError(f"cannot reach {goal} from {start} with the page's keys")


@dataclass
class Tally:
    """Key presses, per landmark and in all."""

    presses: int = 0
    by_id: dict[str, int] = field(default_factory=dict)
    reference_steps: list[int] = field(default_factory=list)
    query_error_us: list[int] = field(default_factory=list)
    keys: dict[str, int] = field(default_factory=dict)
    kinds: dict[str, dict[str, int]] = field(default_factory=dict)
    """Per landmark charged, its presses by kind (:func:`kind_of`)."""
    _open: dict[str, int] = field(default_factory=dict)

    def add(self, key: str, role: str = "") -> None:
        """Count one press of ``key``, made with the keys acting on ``role``."""
        self.presses += 1
        self.keys[key] = self.keys.get(key, 0) + 1
        kind = kind_of(key, role)
        self._open[kind] = self._open.get(kind, 0) + 1

    def charge(self, lid: str, n: int) -> None:
        """Count ``n`` presses (already added) against landmark ``lid``."""
        self.by_id[lid] = self.by_id.get(lid, 0) + n
        mine = self.kinds.setdefault(lid, {})
        for kind, k in self._open.items():
            mine[kind] = mine.get(kind, 0) + k
        self._open = {}

    def uncharged(self) -> None:
        """Presses since the last landmark belong to none (speed, Space): drop their kinds."""
        self._open = {}

    def kinds_per_landmark(self, skip: int = 0) -> dict[str, float]:
        """Mean presses of each kind per landmark, the first ``skip`` landmarks left out."""
        rows = list(self.kinds.values())[skip:]
        names = sorted({k for r in rows for k in r})
        return {k: round(sum(r.get(k, 0) for r in rows) / max(len(rows), 1), 2) for k in names}

    def table(self) -> str:
        """The presses of each landmark by kind, one row each in marking order, then the mean."""
        rows = list(self.kinds.items())
        names = sorted({k for _lid, r in rows for k in r})
        head = ["landmark", "all", *names]
        body = [[lid, str(self.by_id.get(lid, 0)), *(str(r.get(k, 0)) for k in names)]
                for lid, r in rows]
        mean = self.kinds_per_landmark()
        body.append(["mean", f"{np.mean(self.per_landmark):.2f}" if rows else "0",
                     *(f"{mean.get(k, 0):.2f}" for k in names)])
        widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
        return "\n".join("  ".join(c.rjust(w) for c, w in zip(x, widths, strict=True))
                         for x in [head, *body])

    @property
    def per_landmark(self) -> list[int]:
        """Presses spent on each landmark (those between landmarks: speed, Space, excluded)."""
        return list(self.by_id.values())


def kind_of(key: str, role: str) -> str:
    """What a press is for: stepping in a traverse, a thumbnail, or the key (M, G, N, ], ...)."""
    if "Arrow" in key or key in ("PageUp", "PageDown"):
        return f"{role or 'page'} steps"
    if key.isdigit():
        return f"{role or 'page'} thumbnails"
    if key in ("j", "Shift+J"):
        return "j"
    return {" ": "Space"}.get(key, key.lower() if len(key) == 1 else key)


class KeyboardAnnotator:
    """Drive ``page`` (a Playwright page showing the workbench) with keys only.

    Args:
        page: the open page (ready).
        query, reference: what the annotator knows of each traverse.
        wait_ms: how long to wait for the page to show a state (a hang guard).

    """

    def __init__(self, page: Any, query: Side, reference: Side, *, wait_ms: int = 120_000,
                 accept: bool = True, enter: bool = True, thumbnails: bool = True):
        self.page = page
        self.accept = accept
        """Press A when the match the page shows is the landmark's frame (else G and step)."""
        self.enter = enter
        """Enter for M then G (and to the next unpaired landmark); else M and G apart."""
        self.side = {"query": query, "reference": reference}
        if thumbnails:  # the strip's times, as the page has them (keys 1-9)
            for role, sd in self.side.items():
                sd.thumbs = np.asarray(page.evaluate(
                    "(r) => window.EvprDebug.thumbs(r)", role), dtype=np.int64)
        self.wait_ms = wait_ms
        self.tally = Tally()
        self.ids: dict[str, str] = {}
        """The page's id of each landmark, by the caller's name."""

    def next_id(self) -> str:
        """The id the page says M will give (its pairing line)."""
        return str(self.page.locator("#pairing").get_attribute("data-id"))

    def press(self, key: str, role: str = "") -> None:
        """Press ``key`` once, counted (``role``: the traverse the keys act on, if stepping)."""
        self.tally.add(key, role)
        self.page.keyboard.press(key)

    def now(self, role: str) -> int:
        """The page's current time in ``role``."""
        return int(self.page.locator(f"#viewer-{role}").get_attribute("data-t-us"))

    def _wait(self, predicate: str, arg: Any) -> None:
        poll(self.page, predicate, arg, self.wait_ms)

    def wait_time(self, role: str, t: int) -> None:
        """Wait until the page is at ``t`` in ``role``."""
        self._wait("([r, t]) => document.querySelector(`#viewer-${r}`).dataset.tUs === t",
                   [role, str(t)])

    def wait_active(self, role: str) -> None:
        """Wait until the keys act on ``role``."""
        self._wait("(r) => document.body.dataset.active === r", role)

    def wait_rows(self, role: str, lid: str) -> None:
        """Wait until landmark ``lid`` is marked in ``role`` and saved."""
        cell = 2 if role == "query" else 3
        self._wait(
            "([id, c]) => {"
            " const tr = document.querySelector(`#landmark-rows tr[data-id='${id}']`);"
            " return !!tr && !tr.children[c - 1].querySelector('.missing') &&"
            " document.querySelector('#save-status').dataset.state !== 'saving' &&"
            " document.querySelector('#save-status').dataset.state !== 'unsaved'; }",
            [lid, cell])

    def step_to(self, role: str, t_us: int) -> int:
        """Step ``role`` to the frame nearest ``t_us``; returns the presses it took."""
        side = self.side[role]
        goal = side.target(t_us)
        keys = side.path(self.now(role), goal, self.marks(role))
        for k in keys:
            self.press(k, role)
        self.wait_time(role, goal)
        return len(keys)

    def mark_query_by_playing(self, landmarks: Sequence[tuple[str, int, int]], speeds_up: int,
                              poll_s: float = 0.005) -> dict[str, int]:
        """Play the query and press M as each landmark goes by: one press each, plus Space.

        Returns the time each landmark was marked at (the frame shown when M went).
        """
        marked: dict[str, int] = {}
        for _ in range(speeds_up):
            self.press(".")
        self.press(" ")
        self.tally.uncharged()
        for lid, q_t, _r in sorted(landmarks, key=lambda x: x[1]):
            while self.now("query") < q_t:
                time.sleep(poll_s)
            page_id = self.next_id()
            self.press("m")
            self.tally.charge(lid, 1)
            self.ids[lid] = page_id
            self.wait_rows("query", page_id)
            t = self._marked_at("query", page_id)
            marked[lid] = t
            self.tally.query_error_us.append(t - q_t)
        self.press(" ")
        self.tally.uncharged()
        return marked

    def rows(self) -> dict[str, list[dict[str, Any]]]:
        """The page's landmarks of both traverses (saved or not)."""
        return dict(self.page.evaluate("() => window.EvprDebug.rows()"))

    def marks(self, role: str) -> list[int]:
        """The times of the landmarks marked in ``role``."""
        return [int(r["t_us"]) for r in self.rows()[role]]

    def enter_goes_to(self) -> int | None:
        """Where Enter takes the query when it goes to a landmark already marked (app.js
        ``goOn``): the unpaired one here, else the next unpaired (the first when none
        follows); None when it would mark this frame or has nowhere to go."""
        rows = self.rows()
        paired = {r["id"] for r in rows["reference"]}
        shown = self.side["query"]._shown(self.now("query"))
        here = [r for r in rows["query"] if int(r["t_us"]) == shown]
        if not here:
            return None
        if here[0]["id"] not in paired:
            return shown
        todo = sorted(int(r["t_us"]) for r in rows["query"] if r["id"] not in paired)
        later = [t for t in todo if t > shown]
        return (later or todo)[0] if todo else None

    def go(self, key: str) -> None:
        """Press ``key`` (G or Enter) and wait until the reference is where it went."""
        went = self.page.evaluate("Number(document.body.dataset.went || 0)")
        self.press(key)
        self._wait("(n) => Number(document.body.dataset.went || 0) > n", went)
        self.wait_active("reference")

    def _marked_at(self, role: str, lid: str) -> int:
        return int(self.page.evaluate(
            "([r, id]) => window.EvprDebug.rows()[r].find((x) => x.id === id).t_us", [role, lid]))

    def shown_match(self) -> int | None:
        """The reference frame the page shows as the match of the query's frame (None: none).

        Waits until the match shown is that of the query's current frame.
        """
        deadline = time.monotonic() + self.wait_ms / 1000
        while True:
            q, go = self.page.evaluate(
                "() => [document.querySelector('#preview').dataset.queryTUs,"
                " document.querySelector('#preview').dataset.goTUs]")
            if q == self.page.locator("#viewer-query").get_attribute("data-t-us"):
                return int(go) if go else None
            if time.monotonic() > deadline:
                raise TimeoutError("the page never showed the match of the query's frame")
            time.sleep(0.02)

    def select_marked(self, t_marked: int, marked: Sequence[int]) -> int:
        """Move the query to its landmark at ``t_marked`` with [ ] (and Home, End); presses."""
        times = sorted(marked)
        here = self.now("query")
        options: list[tuple[list[str], int]] = [([], here)]
        options.append((["Home"], self.side["query"].start_us))
        options.append((["End"], self.side["query"].end_us))
        best: list[str] | None = None
        for prefix, at in options:
            ahead = [x for x in times if x > at]
            behind = [x for x in times if x < at]
            if t_marked in ahead:
                keys = prefix + ["]"] * (ahead.index(t_marked) + 1)
            elif t_marked in behind:
                keys = prefix + ["["] * (len(behind) - behind.index(t_marked))
            else:
                keys = prefix
            if best is None or len(keys) < len(best):
                best = keys
        assert best is not None
        for k in best:
            self.press(k)
        self.wait_time("query", t_marked)
        return len(best)

    def pair(self, lid: str, q_t: int, r_t: int, *, marked: dict[str, int] | None = None) -> None:
        """Mark ``lid`` in the query (unless ``marked`` has it) and in the reference.

        The reference is reached by G (match or prediction) and steps from there; M there
        pairs the mark and hands the keys back to the query.
        """
        before = self.tally.presses
        self.wait_active("query")
        gone = False  # the reference is at the match already (Enter went there)
        if marked is not None and lid in marked:
            if self.enter and self.enter_goes_to() == marked[lid]:
                self.go("Enter")
                gone = True
            else:
                self.select_marked(marked[lid], list(marked.values()))
        else:
            self.step_to("query", q_t)
        page_id = self.ids[lid] if lid in self.ids else self.next_id()
        if not gone and self.accept and \
                self.shown_match() == self.side["reference"].target(r_t):
            # The page shows the landmark's own frame as the match: A marks it there.
            self.ids[lid] = page_id
            self.press("a")
            self.wait_rows("query", page_id)
            self.wait_rows("reference", page_id)
            self.tally.reference_steps.append(0)
            self.tally.charge(lid, self.tally.presses - before)
            return
        if not gone:
            new = lid not in self.ids
            self.ids[lid] = page_id
            if self.enter:  # marks (when new) and goes in one press
                self.go("Enter")
            else:
                if new:
                    self.press("m")
                    self.wait_rows("query", page_id)
                self.go("g")
            self.wait_rows("query", page_id)
        self.tally.reference_steps.append(self.step_to("reference", r_t))
        # The pairing line says which landmark M pairs with; N cycles when it is another.
        for _ in range(len(self.ids) + 1):
            if self.next_id() == page_id:
                break
            self.press("n")
        self.press("m")
        self.wait_rows("reference", page_id)
        self.wait_active("query")
        self.tally.charge(lid, self.tally.presses - before)


def guide_order(landmarks: Sequence[tuple[str, int, int]]) -> list[tuple[str, int, int]]:
    """The order the guide asks for: the first, the last, then the rest front to back."""
    if len(landmarks) <= 2:
        return list(landmarks)
    return [landmarks[0], landmarks[-1], *landmarks[1:-1]]


# --- the benchmark's browser part -------------------------------------------------------

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update"]


def _truth(specs: Sequence[Any], build: dict[str, Any], n: int) -> list[tuple[str, int, int]]:
    """``n`` landmarks both drives pass, evenly along the route: (name, query µs, reference µs)."""
    drives = build["drives"]
    passes = {}
    for spec in specs:
        origin = int(drives[spec.role]["origin_us"])
        passes[spec.role] = {p.landmark_id: origin + p.t_us
                             for p in spec.traverse().landmark_passes()}
    common = sorted(set(passes["query"]) & set(passes["reference"]),
                    key=lambda i: passes["query"][i])
    # Not in the first or last seconds (before the first frame, after the last).
    common = common[1:-1]
    pick = np.unique(np.linspace(0, len(common) - 1, min(n, len(common))).round().astype(int))
    return [(f"S{common[i]}", passes["query"][common[i]], passes["reference"][common[i]])
            for i in pick]


def _start_page(pw: Any, cmd: list[str], profile: str
                ) -> tuple[Any, Any, Any, dict[str, float], list[str]]:
    """Start ``evpr-dataset annotate``; open its page; time until both images are shown.

    Times: ``server_s`` to the printed URL, ``browser_s`` to start Chromium (an annotator
    has one open already), ``page_s`` from opening the URL to both images shown, ``s`` all.
    """
    import subprocess

    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    url = None
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line.rstrip())
        if line.startswith("open "):
            url = line.split(" ", 1)[1].strip()
            break
    if url is None:
        raise RuntimeError("annotate did not start:\n" + "\n".join(lines[-20:]))
    # The rest of its output (the indexing's progress on a first start) is kept, and the
    # pipe drained so the server never blocks writing to it.
    threading.Thread(target=lambda: lines.extend(ln.rstrip() for ln in proc.stdout or ()),
                     daemon=True).start()
    t_server = time.monotonic()
    ctx = pw.chromium.launch_persistent_context(
        profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
        viewport={"width": 1600, "height": 1000})
    try:
        page = ctx.new_page()
        t_browser = time.monotonic()
        page.goto(url)
        page.wait_for_selector("body[data-ready='1']", timeout=600_000)
        poll(page, "() => ['query', 'reference'].every((r) => "
                   "document.querySelector(`#viewer-${r} .frame img`).dataset.tUs)", None,
             600_000)
    except BaseException:
        _stop(proc, ctx)
        raise
    end = time.monotonic()
    took = {"s": end - t0, "server_s": t_server - t0, "browser_s": t_browser - t_server,
            "page_s": end - t_browser}
    return proc, ctx, page, {k: round(v, 2) for k, v in took.items()}, lines


def _stop(proc: Any, ctx: Any) -> None:
    import signal

    ctx.close()
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except Exception:
        proc.kill()


def run_browser(cache: Any, specs: Sequence[Any], build: dict[str, Any], n: int, *,
                play_speeds_up: int = 0, accept: bool = True) -> dict[str, Any]:
    """Start-up twice, then mark ``n`` landmarks by keyboard; the figures as a dict."""
    import sys
    import tempfile
    from pathlib import Path

    from playwright.sync_api import sync_playwright

    from evpr_dataset.annotation import Traverse

    cache = Path(cache)
    by_role = {s.role: cache / f"{s.name}.mcap" for s in specs}
    for role in by_role:
        for f in cache.glob(f"{by_role[role].stem}.landmarks.csv"):
            f.unlink()
    cmd = [sys.executable, "-c", "from evpr_dataset.cli import main; main()", "annotate",
           "--query", str(by_role["query"]), "--reference", str(by_role["reference"])]
    out: dict[str, Any] = {"startup_s": []}
    with sync_playwright() as pw:
        for run in ("first", "second"):
            profile = tempfile.mkdtemp(prefix="evpr-bench-")
            proc, ctx, page, took, lines = _start_page(pw, cmd, profile)
            out["startup_s"].append({"run": run, **took,
                                     "built_index": any("index built now" in ln for ln in lines)})
            print(f"start-up ({run} run): {took['s']:.1f} s to a usable page (server "
                  f"{took['server_s']:.1f} s, Chromium {took['browser_s']:.1f} s, page "
                  f"{took['page_s']:.1f} s)", flush=True)
            if run == "first":
                _stop(proc, ctx)
        try:  # the server stops however the marking ends
            truth = _truth(specs, build, n)
            with Traverse(by_role["query"], role="query") as q, \
                    Traverse(by_role["reference"], role="reference") as r:
                sides = [Side(t.start_us, t.end_us, np.asarray(t.frame_times), 50_000)
                         for t in (q, r)]
            bot = KeyboardAnnotator(page, sides[0], sides[1], wait_ms=600_000, accept=accept)
            t0 = time.monotonic()
            marked = None
            if play_speeds_up:
                marked = bot.mark_query_by_playing(truth, play_speeds_up)
            for name, q_t, r_t in guide_order(truth):
                bot.pair(name, q_t, r_t, marked=marked)
            wall = time.monotonic() - t0
        finally:
            _stop(proc, ctx)
    per = bot.tally.per_landmark
    out |= {
        "landmarks": len(per), "presses": bot.tally.presses,
        "presses_per_landmark": round(bot.tally.presses / max(len(per), 1), 2),
        "presses_per_landmark_after_first_two":
            round(float(np.mean(per[2:])), 2) if len(per) > 2 else None,
        "reference_steps_after_g_mean": round(float(np.mean(bot.tally.reference_steps)), 2),
        "marking_wall_s": round(wall, 1), "keys": bot.tally.keys,
        "presses_by_kind_per_landmark": bot.tally.kinds_per_landmark(),
        "presses_by_kind_per_landmark_after_first_two": bot.tally.kinds_per_landmark(2),
        "mode": (f"query by playing ({play_speeds_up} speed-ups)" if play_speeds_up
                 else "query by stepping") + ("" if accept else ", without A"),
    }
    if bot.tally.query_error_us:
        err = np.abs(np.asarray(bot.tally.query_error_us)) / 1e3
        out["query_mark_error_ms"] = {"median": round(float(np.median(err)), 1),
                                      "max": round(float(err.max()), 1)}
    print("presses per landmark, by kind (in the order marked):\n" + bot.tally.table(), flush=True)
    print(f"{out['landmarks']} landmarks: {out['presses']} presses, "
          f"{out['presses_per_landmark']} per landmark, {wall:.0f} s; per landmark by kind: "
          f"{out['presses_by_kind_per_landmark']}", flush=True)
    return out
