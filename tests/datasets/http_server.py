"""A small HTTP file server on 127.0.0.1 for download tests: Range requests and failures.

``FileServer(files)`` serves ``files`` (name -> bytes) at ``server.base_url``; a query
string (``?download=1``) is ignored.  Modes, set per file name before a request:

* ``drop_after[name] = n``: send only ``n`` bytes of the body (the full length announced),
  then close the connection; ``drops_left[name]`` limits how many responses do so;
* ``ignore_range``: answer 200 with the whole file even when a range is asked for;
* ``missing``: answer 404;
* ``answers[name]``: statuses (e.g. 503) to answer, one per request, before serving;
* ``redirect[name] = path``: answer 302 to another path (Zenodo's ``?download=1`` does).

``requests`` lists ``(name, Range header or None)`` for every request, in order.
"""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        """Keep the test output clean."""

    def do_GET(self) -> None:
        owner = self.server.owner
        name = self.path.split("?", 1)[0].lstrip("/")
        asked = self.headers.get("Range")
        with owner.lock:
            owner.requests.append((name, asked))
            answers = owner.answers.get(name)
            status = answers.pop(0) if answers else None
        if name in owner.redirect:
            self.send_response(302)
            self.send_header("Location", owner.redirect[name])
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        if status is not None or name in owner.missing or name not in owner.files:
            code = status if status is not None else 404
            self.send_response(code)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        data = owner.files[name]
        start = 0
        if asked and name not in owner.ignore_range:
            start = int(asked.removeprefix("bytes=").split("-")[0])
            if start >= len(data):
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{len(data)}")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        else:
            self.send_response(200)
        body = data[start:]
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Accept-Ranges", "bytes")
        self.end_headers()
        cut = owner.drop_after.get(name)
        with owner.lock:
            left = owner.drops_left.get(name, 1 << 30)
            dropping = cut is not None and left > 0
            if dropping:
                owner.drops_left[name] = left - 1
        if dropping and cut is not None:
            self.wfile.write(body[:cut])
            self.wfile.flush()
            self.close_connection = True
            return
        self.wfile.write(body)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    owner: FileServer


class FileServer:
    """Serve ``files`` on 127.0.0.1 in a thread (a context manager; see the module notes)."""

    def __init__(self, files: dict[str, bytes]) -> None:
        self.files = dict(files)
        self.requests: list[tuple[str, str | None]] = []
        self.drop_after: dict[str, int] = {}
        self.drops_left: dict[str, int] = {}
        self.ignore_range: set[str] = set()
        self.missing: set[str] = set()
        self.answers: dict[str, list[int]] = {}
        self.redirect: dict[str, str] = {}
        self.lock = threading.Lock()
        self._httpd = _Server(("127.0.0.1", 0), _Handler)
        self._httpd.owner = self
        # A short poll: shutdown() waits up to one poll interval.
        self._thread = threading.Thread(target=self._httpd.serve_forever, args=(0.02,),
                                        daemon=True)

    @property
    def base_url(self) -> str:
        """The folder URL the files are served under."""
        return f"http://127.0.0.1:{self._httpd.server_address[1]}/"

    def asked(self, name: str) -> list[str | None]:
        """The Range headers of the requests for ``name``, in order."""
        return [r for n, r in self.requests if n == name]

    def __enter__(self) -> FileServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=10)
