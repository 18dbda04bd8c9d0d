"""Make the README's screenshots of the workbench: ``python -m tests.annotation.screenshots docs``.

Builds two synthetic traverses (the query with APS frames, the reference with events
only and a stop), marks a few landmarks, and photographs the page in Debian's headless
Chromium: the workbench with the interpolated match and the pairing line, a tab that
lost a race with another one, and a pair marked out of order.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

from playwright.sync_api import sync_playwright

from evpr_dataset.annotation import AnnotationServer, Traverse, Workbench
from tests.annotation.conftest import CHROMIUM, CHROMIUM_ARGS
from tests.annotation.scenes import write_traverse
from tests.conftest import T0_US

REFERENCE_OFFSET_US = 86_400_000_000  # the next day


def main(out: Path) -> None:
    """Write ``annotate.png``, ``annotate-conflict.png`` and ``annotate-order.png`` into ``out``."""
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    cwd = Path.cwd()
    work = Path(tempfile.mkdtemp(prefix="evpr-shots-"))
    profile = tempfile.mkdtemp(prefix="evpr-chromium-")
    try:
        query = write_traverse(work / "sunset1.mcap", duration_s=8.0, rate_hz=150_000,
                               sign_s=3.0, seed=0)
        reference = write_traverse(work / "sunset2.mcap", frames=False, duration_s=10.0,
                                   stop=(3.5, 6.0), rate_hz=250_000, sign_s=2.6, seed=1,
                                   start_offset_us=REFERENCE_OFFSET_US)
        r0 = T0_US + REFERENCE_OFFSET_US
        # Relative landmark paths, as `annotate` run in the recordings' folder has them:
        # the messages name the files as `gt check sunset1.landmarks.csv ...` would.
        os.chdir(work)
        with Traverse(query, role="query") as q, Traverse(reference, role="reference") as r:
            bench = Workbench(q, r, Path("sunset1.landmarks.csv"),
                              Path("sunset2.landmarks.csv"))
            bench.update(0, {
                "query": [
                    {"id": "L001", "t_us": T0_US + 1_000_000, "label": "bus stop sign"},
                    {"id": "L002", "t_us": T0_US + 3_000_000, "label": "street light"},
                    {"id": "L003", "t_us": T0_US + 6_500_000, "label": "intersection"},
                    {"id": "L004", "t_us": T0_US + 7_600_000, "label": "give way sign"},
                ],
                "reference": [  # L003 is not marked here yet
                    {"id": "L001", "t_us": r0 + 900_000, "label": "bus stop sign"},
                    {"id": "L002", "t_us": r0 + 2_600_000, "label": "street light"},
                    {"id": "L004", "t_us": r0 + 9_400_000, "label": "give way sign"},
                ],
            })
            with AnnotationServer(bench) as server, sync_playwright() as pw:
                server.start()
                ctx = pw.chromium.launch_persistent_context(
                    profile, executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS,
                    viewport={"width": 1400, "height": 940},
                )
                page = ctx.new_page()
                page.goto(server.url)
                page.wait_for_selector("body[data-ready='1']")
                for _ in range(8):
                    page.keyboard.press("Shift+ArrowRight")
                page.locator("#preview-text", has_text="query 4.000 s").wait_for()
                page.keyboard.press("g")  # the reference is active after G
                page.locator("#viewer-reference .status .time", has_text="6.0").wait_for()
                page.locator("#pairing", has_text="pair with L003").wait_for()
                page.wait_for_timeout(400)
                page.screenshot(path=str(out / "annotate.png"))

                other = ctx.new_page()
                other.goto(server.url)
                other.wait_for_selector("body[data-ready='1']")
                page.keyboard.press("Tab")
                page.keyboard.press("ArrowRight")
                page.keyboard.press("m")
                page.locator("#save-status", has_text="revision 2").wait_for()
                other.keyboard.press("End")
                other.keyboard.press("p")
                other.wait_for_selector("#save-status[data-state='conflict']")
                other.wait_for_timeout(300)
                other.screenshot(path=str(out / "annotate-conflict.png"),
                                 clip={"x": 0, "y": 0, "width": 1400, "height": 470})

                third = ctx.new_page()
                third.set_viewport_size({"width": 1400, "height": 1200})
                third.goto(server.url)
                third.wait_for_selector("body[data-ready='1']")
                third.locator("#viewer-reference h2").click()  # the active traverse
                third.keyboard.press("End")
                third.locator("#landmark-rows tr[data-id='L003'] td.id").click()
                third.locator("#pairing", has_text="out of order").wait_for()
                third.keyboard.press("m")
                third.wait_for_selector("#save-status[data-state='invalid']")
                third.wait_for_timeout(300)
                box = third.locator("#landmarks").bounding_box()
                table = third.locator("#landmarks .table-wrap").bounding_box()
                assert box is not None and table is not None
                third.screenshot(path=str(out / "annotate-order.png"), clip={
                    "x": box["x"] - 8, "y": box["y"] - 8, "width": box["width"] + 16,
                    "height": table["y"] + table["height"] - box["y"] + 20})
                ctx.close()
    finally:
        os.chdir(cwd)
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs"))
