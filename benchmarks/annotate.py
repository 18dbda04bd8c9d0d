"""Annotating two long drives in the browser: start-up time and key presses per landmark.

    python benchmarks/annotate.py [--cache annotate-cache] [--minutes 20] [--landmarks 50]
    python benchmarks/annotate.py --build-only      # simulate the drives, nothing else

1. **Drives.** Two traverses of one simulated route (:mod:`evpr_dataset.sim`), a day and a
   sunset drive of about ``--minutes`` each, recorded through the mocked camera as the demo
   records them (:func:`evpr_dataset.demo.pipeline.record_traverse`).  Simulating is slow
   (some 1.5 simulated seconds per second on a quiet core), so the recordings are built
   once into ``--cache`` and reused; how long that took is printed, and kept in
   ``CACHE/NAME.json``.
2. **Start-up.** ``evpr-dataset annotate`` on the pair, twice: the first run builds the
   index of each recording (frame times, event-rate timeline, thumbnails) beside it, the
   second loads it.  The time to a usable page (both images shown) is measured in
   Debian's Chromium through Playwright.
3. **Marking.** ``--landmarks`` landmarks, the simulator's own (the places it knows both
   drives pass), are marked in both drives through the keyboard only, as an annotator
   would: the first and the last landmark first, as the annotation guide says, then the
   rest front to back, each found in the query by stepping to it (or, with ``--play``,
   marked with M as the playing query passes it), then paired in the reference: by A
   when the match the page shows is the landmark's frame, else by G (the match, snapped
   to the look-alike frame) plus arrow presses to the exact frame and M.  Every key press
   is counted; the presses per landmark, by kind of key (query steps, reference steps,
   M, G, A, ...), and the wall time are printed (``--no-accept``: never A).

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

# Run as `python benchmarks/annotate.py` from a checkout: the browser half is imported
# as `benchmarks.annotate_browser`.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evpr_dataset.demo.pipeline import TraverseSpec, record_traverse

ROUTE_SEED = 3
SECONDS_PER_KM = {"day": 183.0, "sunset": 169.0}
"""Roughly how long a drive of one km of the simulator's route takes (for the route length)."""


def drive_specs(minutes: float) -> tuple[TraverseSpec, TraverseSpec]:
    """The reference (day) and query (sunset) drives of a route about ``minutes`` long."""
    route_m = min(10_000.0, max(100.0, minutes * 60.0 / SECONDS_PER_KM["day"] * 1000.0))
    route_m = float(round(route_m))
    return (TraverseSpec("reference", "day", "day", 11, route_m, ROUTE_SEED),
            TraverseSpec("query", "sunset", "sunset", 12, route_m, ROUTE_SEED))


def _recorded(path: Path) -> dict[str, Any] | None:
    """What a finished recording of the cache holds (None when absent or unfinished)."""
    from evpr_dataset.demo.truth import simulated_traverse
    from evpr_dataset.recording import RecordingReader

    if not path.is_file():
        return None
    try:
        traverse, origin = simulated_traverse(path)
        with RecordingReader(path) as reader:
            s = reader.summary()
    except Exception:
        return None
    if s.end_us is None or s.end_us - origin < traverse.duration_us - 500_000:
        return None
    return {"file": path.name, "duration_s": round((s.end_us - origin) / 1e6, 1),
            "frames": s.frames, "events": s.events, "origin_us": origin,
            "size_mib": round(path.stat().st_size / 2**20, 1)}


def build_drives(cache: Path, minutes: float, only: str | None = None) -> dict[str, Any]:
    """Record the drives into ``cache`` unless they are there already; what it took.

    Each drive is recorded under a temporary name and renamed when whole, with its figures
    in ``NAME.json``; ``only`` records one role (run two processes to build both at once).
    """
    cache.mkdir(parents=True, exist_ok=True)
    specs = drive_specs(minutes)
    info: dict[str, Any] = {"minutes": minutes, "route_m": specs[0].route_m, "drives": {}}
    for spec in specs:
        if only is not None and spec.role != only:
            continue
        path = cache / f"{spec.name}.mcap"
        note = cache / f"{spec.name}.json"
        kept = json.loads(note.read_text()) if note.is_file() else None
        if kept is not None and kept.get("minutes") == minutes and path.is_file():
            info["drives"][spec.role] = kept | {"reused": True}
            continue
        found = _recorded(path)
        if found is not None:  # recorded, figures lost: the build time is unknown
            info["drives"][spec.role] = found | {"wall_s": None, "reused": True}
            continue
        part = cache / f"{spec.name}.building.mcap"
        t0 = time.monotonic()
        rec = record_traverse(spec, part, overwrite=True, progress=False)
        part.rename(path)
        drive = {
            "minutes": minutes, "file": path.name, "wall_s": round(time.monotonic() - t0, 1),
            "duration_s": rec.capture.get("duration_s"), "frames": rec.capture.get("frames"),
            "events": rec.capture.get("events"), "origin_us": rec.origin_us,
            "size_mib": round(path.stat().st_size / 2**20, 1),
        }
        note.write_text(json.dumps(drive, indent=2))
        info["drives"][spec.role] = drive | {"reused": False}
        print(f"built {path} in {drive['wall_s']} s", flush=True)
    return info


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object last."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, default=Path("annotate-cache"))
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--landmarks", type=int, default=50)
    ap.add_argument("--build-only", action="store_true")
    ap.add_argument("--only", choices=("query", "reference"), default=None,
                    help="build only this drive (two processes build both at once)")
    ap.add_argument("--play", type=int, default=0, metavar="N",
                    help="mark the query by playing it, N speed-ups above 1x (e.g. 2: 4x)")
    ap.add_argument("--no-accept", action="store_true",
                    help="never press A (accept the match shown): G and steps every time")
    ap.add_argument("--fresh-index", action="store_true",
                    help="delete the stored indexes first, so the first run builds them")
    args = ap.parse_args(argv)
    build = build_drives(args.cache, args.minutes, args.only)
    print(f"drives: {json.dumps(build)}", flush=True)
    result: dict[str, Any] = {"build": build}
    if not args.build_only:
        from benchmarks.annotate_browser import run_browser

        if args.fresh_index:
            for spec in drive_specs(args.minutes):
                shutil.rmtree(args.cache / f"{spec.name}.mcap.annotate", ignore_errors=True)
        result |= run_browser(args.cache, drive_specs(args.minutes), build, args.landmarks,
                              play_speeds_up=args.play, accept=not args.no_accept)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
