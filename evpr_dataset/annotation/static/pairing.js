// evpr-dataset annotate: which landmark a new mark pairs with.  Pure functions over the
// page's rows (no DOM, no server), so the page can show the choice before the mark is
// made, on exactly the rows the mark will be added to, and tests can call them directly.
"use strict";

(function (root) {
  const OTHER = { query: "reference", reference: "query" };
  const byTime = (a, b) => a.t_us - b.t_us;

  // The next free id of the L001, L002... series over both traverses.
  function nextId(rows) {
    let top = 0;
    for (const role of ["query", "reference"]) {
      for (const r of rows[role]) {
        const m = /^L(\d+)$/.exec(r.id);
        if (m) top = Math.max(top, parseInt(m[1], 10));
      }
    }
    return "L" + String(top + 1).padStart(3, "0");
  }

  // What a mark at time t in traverse `role` pairs with.
  //
  // rows: {query: [...], reference: [...]} of {id, t_us}; pick: the annotator's explicit
  // choice — undefined for none, null for a new id, or an id.
  //
  // Candidates are the landmarks of the other traverse that this one lacks.  A candidate
  // is *in order* when pairing it keeps every pair in the same order in both traverses
  // (what `gt check` demands): it lies, in the other traverse, between the pairs that
  // surround t here.  The suggestion is the in-order candidate nearest to where t falls in
  // the other traverse — interpolated between those two pairs, or at the same distance
  // from the one pair on one side — so a landmark left out of one traverse is skipped
  // rather than taken, as the oldest unpaired one was.  With nothing paired yet there is
  // no telling where t falls (the recordings need not start at the same place), and the
  // first candidate is suggested: landmarks are paired in route order.  With no candidate
  // in order the mark starts a new id.
  function choose(rows, role, t, pick) {
    const other = OTHER[role];
    const mine = new Set(rows[role].map((r) => r.id));
    const theirs = new Map(rows[other].map((r) => [r.id, r]));
    const paired = rows[role].filter((r) => theirs.has(r.id)).sort(byTime);
    let prev = null, next = null;
    for (const r of paired) {
      if (r.t_us <= t) prev = r;
      else { next = r; break; }
    }
    const at = (r) => theirs.get(r.id).t_us;
    const lo = prev ? at(prev) : -Infinity;
    const hi = next ? at(next) : Infinity;
    let estimate = null;
    if (prev && next) {
      const span = next.t_us - prev.t_us;
      estimate = at(prev) + (span > 0 ? (t - prev.t_us) * (at(next) - at(prev)) / span : 0);
    } else if (prev) {
      estimate = at(prev) + (t - prev.t_us);
    } else if (next) {
      estimate = at(next) - (next.t_us - t);
    }
    const candidates = rows[other].filter((r) => !mine.has(r.id)).sort(byTime).map((r) => ({
      id: r.id, t_us: r.t_us, inOrder: r.t_us > lo && r.t_us < hi,
    }));
    // The first in order wins a tie, and is the one taken when nothing is paired.
    let nearest = null;
    const off = (c) => (estimate === null ? 0 : Math.abs(c.t_us - estimate));
    for (const c of candidates) {
      if (c.inOrder && (nearest === null || off(c) < off(nearest))) nearest = c;
    }
    const newId = nextId(rows);
    let chosen = nearest;
    let how = !nearest ? "new id" : estimate === null ? "first in order" : "nearest in order";
    if (pick === null) {
      chosen = null;
      how = "chosen: new id";
    } else if (pick !== undefined) {
      const c = candidates.find((x) => x.id === pick);
      if (c) { chosen = c; how = "selected"; }
    }
    return {
      role, other, t_us: t,
      id: chosen ? chosen.id : newId,
      isNew: !chosen,
      inOrder: chosen ? chosen.inOrder : true,
      how,
      newId,
      prev: prev ? prev.id : null,
      next: next ? next.id : null,
      candidates,
      estimate,
    };
  }

  // The choice after `current` when cycling: candidates in the other traverse's order,
  // then a new id, then round again.  Returns an id, or null for a new id.
  function cycle(choice, step) {
    const order = choice.candidates.map((c) => c.id).concat([null]);
    const here = order.indexOf(choice.isNew ? null : choice.id);
    const n = order.length;
    return order[(((here + (step || 1)) % n) + n) % n];
  }

  // One line saying, before the mark is made, what M will do: the choice, a warning when
  // it would cross a pair, and how to choose another.
  function describe(choice, names) {
    const where = names[choice.role];
    const other = names[choice.other];
    let text;
    if (choice.isNew) {
      text = `M in the ${where} starts a new landmark ${choice.id} (${choice.how})`;
      if (choice.how === "new id" && choice.candidates.length) {
        text += ` — no landmark of the ${other} that the ${where} lacks is in order here`;
      }
    } else {
      text = `M in the ${where} will pair with ${choice.id} (${choice.how})`;
    }
    const hint = choice.candidates.length
      ? " · N: another choice, or click its row" : "";
    let warning = "";
    if (!choice.inOrder) {
      const bounds = choice.prev && choice.next ? `between ${choice.prev} and ${choice.next}`
        : choice.prev ? `after ${choice.prev}` : `before ${choice.next}`;
      warning = `out of order: in the ${other} ${choice.id} is not ${bounds}, as the mark ` +
        `is in the ${where}; gt check will refuse the pair`;
    }
    return { text, warning, hint };
  }

  root.EvprPairing = { choose, cycle, describe, nextId };
})(typeof window !== "undefined" ? window : globalThis);
