"""A headless client of the live view: polls it as the page does, in a process of its own.

``record_mock.py --view`` starts one beside the recording, so the recorder serves a
viewer the whole time (a real browser runs in its own process too).  It asks for the
figures, the event picture and, when it changed, the APS frame, waiting for each answer
and at most every 50 ms, as ``live.js`` does; on SIGTERM it prints what it got as one
JSON line: polls, pictures, frames, bytes, failed requests.

Run on its own: ``python benchmarks/live_view_client.py PORT TOKEN``.
"""

from __future__ import annotations

import http.client
import json
import signal
import subprocess
import sys
import time
from types import FrameType
from typing import Any

MIN_INTERVAL_S = 0.05


def poll(port: int, token: str) -> dict[str, Any]:
    """Poll until SIGTERM; return the counts."""
    counts = {"polls": 0, "pictures": 0, "frames": 0, "bytes": 0, "failed": 0,
              "last_snapshot": 0}
    stop = False

    def on_term(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    headers = {"X-Evpr-Token": token, "Host": f"127.0.0.1:{port}"}
    shown_frame = None
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)

    def get(path: str) -> tuple[int, bytes]:
        conn.request("GET", path, headers=headers)
        res = conn.getresponse()
        return res.status, res.read()

    while not stop:
        started = time.monotonic()
        try:
            code, body = get("/api/state")
            if code != 200:
                counts["failed"] += 1
            else:
                state = json.loads(body)
                counts["polls"] += 1
                counts["last_snapshot"] = state["snapshot"]
                code, png = get("/api/events.png")
                counts["pictures"] += code == 200
                counts["bytes"] += len(body) + len(png)
                frame = state["frame"]
                if frame is not None and frame["index"] != shown_frame:
                    code, png = get("/api/frame.png")
                    counts["frames"] += code == 200
                    counts["bytes"] += len(png)
                    shown_frame = frame["index"]
        except (OSError, http.client.HTTPException, ValueError):
            counts["failed"] += 1
            conn.close()
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        time.sleep(max(0.0, MIN_INTERVAL_S - (time.monotonic() - started)))
    conn.close()
    return counts


class Client:
    """A client process polling the live view on ``port``; :meth:`stop` returns its counts."""

    def __init__(self, port: int, token: str) -> None:
        self._proc = subprocess.Popen([sys.executable, __file__, str(port), token],
                                      stdout=subprocess.PIPE, text=True)

    def stop(self) -> dict[str, Any]:
        """End the client; return what it counted."""
        self._proc.terminate()
        out, _ = self._proc.communicate(timeout=60)
        counts: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
        return counts


if __name__ == "__main__":
    print(json.dumps(poll(int(sys.argv[1]), sys.argv[2])), flush=True)
