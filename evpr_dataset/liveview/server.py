"""The live view's web server: the page, its pictures and its figures, on 127.0.0.1.

Security model: that of :mod:`evpr_dataset.localweb` (127.0.0.1 only, ``Host`` check,
the access token on every request but the static assets, headers that forbid framing,
sniffing, caching and cross-origin embedding).  The page only reads: every method but
``GET`` and ``HEAD`` is refused, and no request names a file.

Routes: ``/`` (the page, ``?token=``), ``/static/*`` (its script and style sheet), and,
with the token in ``X-Evpr-Token``: ``/api/state`` (the figures, JSON),
``/api/events.png`` (the event picture) and ``/api/frame.png`` (the latest APS frame).
Each answer is made from :meth:`LiveView.snapshot`, so the server makes at most one
picture every 50 ms however many tabs poll it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from http import HTTPStatus
from pathlib import Path

from evpr_dataset.davis.capture import CaptureObserver, CaptureStatus
from evpr_dataset.errors import EvprError
from evpr_dataset.events import SensorSize
from evpr_dataset.liveview.view import LiveView
from evpr_dataset.localweb import (
    TOKEN_HEADER,
    HttpError,
    LocalHandler,
    LocalHTTPServer,
    LocalService,
)

_STATIC = {
    "live.js": "text/javascript; charset=utf-8",
    "live.css": "text/css; charset=utf-8",
}


class LiveViewError(EvprError):
    """The live view cannot be served (its port cannot be bound)."""


class _Handler(LocalHandler):
    server: _Server
    server_version = "evpr-record-view"

    def _route(self, method: str, path: str) -> None:
        if method not in ("GET", "HEAD"):
            raise HttpError(HTTPStatus.METHOD_NOT_ALLOWED,
                            f"{method} is not supported: the live view only reads")
        if self._serve_page(path, "evpr_dataset.liveview", _STATIC):
            return
        if not path.startswith("/api/"):
            raise HttpError(HTTPStatus.NOT_FOUND, f"nothing at {path}")
        self._check_token(self.headers.get(TOKEN_HEADER))
        view = self.server.view
        if path == "/api/state":
            self._json(HTTPStatus.OK, view.snapshot().state)
        elif path == "/api/events.png":
            snap = view.snapshot(fresh=False)  # the picture of the state just sent
            self._send(HTTPStatus.OK, snap.events_png, "image/png",
                       {"X-Evpr-Snapshot": str(snap.number)})
        elif path == "/api/frame.png":
            frame = view.frame_png()
            if frame is None:
                raise HttpError(HTTPStatus.NOT_FOUND, "no APS frame yet")
            self._send(HTTPStatus.OK, frame[1], "image/png",
                       {"X-Evpr-Frame-Index": str(frame[0])})
        else:
            raise HttpError(HTTPStatus.NOT_FOUND, f"nothing at {path}")


class _Server(LocalHTTPServer):
    def __init__(self, port: int, view: LiveView, token: str, log_requests: bool) -> None:
        super().__init__(port, _Handler, token=token, command="evpr-dataset record --view",
                         log_requests=log_requests)
        self.view = view


class LiveViewServer(LocalService):
    """Serve a :class:`LiveView` to the browser on ``127.0.0.1``.

    Args:
        view: what the capture hands over.
        port: TCP port; 0 picks a free one.
        token: the access token (a fresh random one by default).
        log_requests: log each request to stderr.

    Use as a context manager; :meth:`start` serves from a background thread, so the
    capture goes on in the calling thread.

    Raises:
        LiveViewError: the port cannot be bound.

    """

    def __init__(self, view: LiveView, *, port: int = 0, token: str | None = None,
                 log_requests: bool = False) -> None:
        super().__init__(lambda p, tok: _Server(p, view, tok, log_requests), port=port,
                         token=token, error=LiveViewError, thread_name="evpr-record-view",
                         port_option="--view-port")


@dataclass(frozen=True)
class ViewHookup:
    """What a capture passes on to ride with the live view (nothing when it is off)."""

    observers: tuple[CaptureObserver, ...]
    on_status: Callable[[CaptureStatus], None] | None
    view: LiveView | None = None
    server: LiveViewServer | None = None


@contextlib.contextmanager
def record_view(enabled: bool, sensor_size: SensorSize, out: Path | None, *, port: int = 0,
                on_status: Callable[[CaptureStatus], None] | None = None,
                announce: Callable[[str], None] | None = None) -> Iterator[ViewHookup]:
    """Serve a live view of a capture for the ``with`` block (``enabled=False``: none).

    Yields the observers and the status callback to give :func:`capture`: the view's
    own, then ``on_status`` (the status line) if given.  ``announce`` is called with the
    page's URL once it is served.  ``out`` is the recording being written (None: none;
    the page then shows no file).
    """
    if not enabled:
        yield ViewHookup((), on_status)
        return
    view = LiveView(sensor_size, out)

    def both(status: CaptureStatus) -> None:
        view.on_status(status)
        if on_status is not None:
            on_status(status)

    with LiveViewServer(view, port=port) as server:
        server.start()
        if announce is not None:
            announce(server.url)
        yield ViewHookup((view,), both, view, server)
