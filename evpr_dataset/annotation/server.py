"""The workbench's web server: the page, its images and the landmark API, on 127.0.0.1.

Security model (the server holds a recording pair and writes two landmark files): that of
:mod:`evpr_dataset.localweb` (127.0.0.1 only, ``Host`` and ``Origin`` checks, the access
token on every request but the static assets, headers that forbid framing, sniffing,
caching and cross-origin embedding), and:

* No request names a file: the server reads the two recordings and the landmark files
  it was started with and its own packaged assets (a fixed list), nothing else.
* Writes (``PUT``) also refuse any ``Origin`` but the server's own.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from http import HTTPStatus
from types import TracebackType
from typing import cast

from evpr_dataset.annotation import match as match_mod
from evpr_dataset.annotation.starting import StartState
from evpr_dataset.annotation.traverse import DEFAULT_STEP_US
from evpr_dataset.annotation.workbench import ROLES, ConflictError, Workbench
from evpr_dataset.errors import AnnotationError
from evpr_dataset.localweb import (
    HOST,
    TOKEN_HEADER,
    HttpError,
    LocalHandler,
    LocalHTTPServer,
    LocalService,
)

__all__ = ["HOST", "TOKEN_HEADER", "AnnotationServer", "ServerOptions"]

MAX_BODY_BYTES = 4 << 20
"""Largest accepted request body: some 30,000 landmarks, far more than a traverse has."""

_STATIC = {
    "app.js": "text/javascript; charset=utf-8",
    "pairing.js": "text/javascript; charset=utf-8",
    "timeline.js": "text/javascript; charset=utf-8",
    "app.css": "text/css; charset=utf-8",
}


@dataclass(frozen=True)
class ServerOptions:
    """How the page steps through a traverse without frames, and the request log."""

    step_us: int = DEFAULT_STEP_US
    log_requests: bool = False


class _Handler(LocalHandler):
    server: _Server
    server_version = "evpr-annotate"

    def _route(self, method: str, path: str) -> None:
        try:
            if method in ("GET", "HEAD"):
                self._get(path)
            elif method == "PUT":
                self._check_same_origin()
                self._check_token(self.headers.get(TOKEN_HEADER))
                self._put(path)
            else:
                raise HttpError(HTTPStatus.METHOD_NOT_ALLOWED, f"{method} is not supported")
        except ConflictError as exc:
            self._error(HTTPStatus.CONFLICT, str(exc), {"current": exc.current})
        except AnnotationError as exc:
            self._error(HTTPStatus.BAD_REQUEST, str(exc))

    # --- routes ---------------------------------------------------------------------

    def _bench(self) -> Workbench:
        bench = self.server.bench
        if bench is None:
            starting = self.server.starting
            raise HttpError(HTTPStatus.SERVICE_UNAVAILABLE,
                             "the recordings are being indexed (once); the page opens when "
                             "they are ready",
                             {"starting": starting.snapshot() if starting else {"tasks": []}})
        return bench

    def _get(self, path: str) -> None:
        if self._serve_page(path, "evpr_dataset.annotation", _STATIC):
            return
        if not path.startswith("/api/"):
            raise HttpError(HTTPStatus.NOT_FOUND, f"nothing at {path}")
        self._check_token(self.headers.get(TOKEN_HEADER))
        bench = self._bench()
        q = self._query()
        if path == "/api/setup":
            self._json(HTTPStatus.OK, {
                "query": bench.traverse("query").describe(),
                "reference": bench.traverse("reference").describe(),
                "query_file": str(bench.landmarks_path("query").name),
                "reference_file": str(bench.landmarks_path("reference").name),
                "query_folder": str(bench.landmarks_path("query").resolve().parent),
                "reference_folder": str(bench.landmarks_path("reference").resolve().parent),
                "step_us": self.server.options.step_us,
            })
        elif path == "/api/landmarks":
            self._json(HTTPStatus.OK, bench.snapshot())
        elif path == "/api/frames":
            traverse = bench.traverse(_role(q))
            self._json(HTTPStatus.OK, {"t_us": [int(t) for t in traverse.frame_times]})
        elif path == "/api/timeline":
            role = _role(q)
            traverse = bench.traverse(role)
            tl = traverse.timeline
            self._json(HTTPStatus.OK, {
                "start_us": tl.start_us, "end_us": tl.end_us, "bin_us": tl.bin_us,
                "rates_hz": tl.rates_hz(),
                "stationary": match_mod.stationary_periods(bench, role),
                "stationary_note": bench.detection_note(role),
                "detected": [{"start_us": p.start_us, "end_us": p.end_us, "source": p.source,
                              "note": p.note} for p in bench.detected_stationary(role)],
            })
        elif path == "/api/image":
            traverse = bench.traverse(_role(q))
            img = traverse.render(
                _int(q, "t_us"), source=q.get("source", "auto"), stretch=q.get("stretch") == "1"
            )
            self._send(HTTPStatus.OK, img.png, "image/png", {
                "X-Evpr-Source": img.source,
                "X-Evpr-T-Us": str(img.t_us),
                "X-Evpr-Events": str(img.events),
                "X-Evpr-Frame-Index": str(img.frame_index),
            })
        elif path == "/api/thumbs":
            self._json(HTTPStatus.OK, bench.traverse(_role(q)).thumbnails())
        elif path == "/api/thumb":
            png = bench.traverse(_role(q)).thumbnail_png(_int(q, "i"))
            # Thumbnails of one index never change: the browser may keep them.
            self._send(HTTPStatus.OK, png, "image/png", {"Cache-Control": "private, max-age=3600"})
        elif path == "/api/match":
            self._json(HTTPStatus.OK, match_mod.preview(bench, _int(q, "t_us")))
        else:
            raise HttpError(HTTPStatus.NOT_FOUND, f"nothing at {path}")

    def _put(self, path: str) -> None:
        if path != "/api/landmarks":
            raise HttpError(HTTPStatus.NOT_FOUND, f"nothing to write at {path}")
        ctype = self.headers.get("Content-Type", "").split(";")[0].strip()
        if ctype != "application/json":
            raise HttpError(HTTPStatus.UNSUPPORTED_MEDIA_TYPE,
                             f"send application/json, not {ctype or 'no content type'}")
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            raise HttpError(HTTPStatus.LENGTH_REQUIRED, "Content-Length is required") from None
        if length < 0 or length > MAX_BODY_BYTES:
            raise HttpError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                             f"body of {length} bytes exceeds {MAX_BODY_BYTES} bytes")
        raw = self.rfile.read(length)
        try:
            body = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise HttpError(HTTPStatus.BAD_REQUEST, f"body is not JSON: {exc}") from None
        if not isinstance(body, dict):
            raise HttpError(HTTPStatus.BAD_REQUEST, "body must be a JSON object")
        base = body.get("base_revision")
        if isinstance(base, bool) or not isinstance(base, int):
            raise HttpError(HTTPStatus.BAD_REQUEST,
                             f"base_revision must be an integer, got {base!r}")
        meta = body.get("meta")
        if meta is not None and not isinstance(meta, dict):
            raise HttpError(HTTPStatus.BAD_REQUEST, "meta must be a JSON object")
        snapshot = self._bench().update(base, {r: body.get(r) for r in ROLES if r in body},
                                            meta)
        self._json(HTTPStatus.OK, snapshot)


def _role(q: dict[str, str]) -> str:
    role = q.get("traverse", "")
    if role not in ROLES:
        raise HttpError(HTTPStatus.BAD_REQUEST, f"traverse={role!r}: use query or reference")
    return role


def _int(q: dict[str, str], key: str) -> int:
    try:
        return int(q[key])
    except (KeyError, ValueError):
        raise HttpError(HTTPStatus.BAD_REQUEST,
                         f"{key} must be an integer number of µs, got {q.get(key)!r}") from None


class _Server(LocalHTTPServer):
    def __init__(self, port: int, bench: Workbench | None, options: ServerOptions,
                 token: str, starting: StartState | None) -> None:
        super().__init__(port, _Handler, token=token, command="evpr-dataset annotate",
                         log_requests=options.log_requests)
        self.bench = bench
        self.options = options
        self.starting = starting


class AnnotationServer(LocalService):
    """Serve an :class:`Workbench` to the browser on ``127.0.0.1``.

    Args:
        bench: the traverses and landmark files; None while they are being opened (the
            API then answers 503 with how far ``starting`` is, until :meth:`attach`).
        port: TCP port; 0 picks a free one.
        options: stepping and logging.
        token: the access token (a fresh random one by default).
        starting: how far the start is, while ``bench`` is None.

    Use as a context manager; :meth:`serve_forever` blocks, :meth:`start` serves from a
    background thread (for tests and embedding).

    Raises:
        AnnotationError: the port cannot be bound.

    """

    def __init__(self, bench: Workbench | None, *, port: int = 0,
                 options: ServerOptions | None = None, token: str | None = None,
                 starting: StartState | None = None) -> None:
        opts = options or ServerOptions()
        super().__init__(lambda p, tok: _Server(p, bench, opts, tok, starting), port=port,
                         token=token, error=AnnotationError, thread_name="evpr-annotate")
        self._annotation_server = cast(_Server, self._server)

    def attach(self, bench: Workbench) -> None:
        """Serve ``bench`` from now on (the start is over)."""
        self._annotation_server.bench = bench

    def serve_while(self) -> _Serving:
        """Serve from a daemon thread for a ``with`` block (the start, while indexing)."""
        return _Serving(self._annotation_server)


class _Serving:
    """Serves ``server`` from a thread inside a ``with`` block; stops (socket kept) after."""

    def __init__(self, server: _Server) -> None:
        self._server = server
        self._thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="evpr-annotate-start", daemon=True)

    def __enter__(self) -> _Serving:
        self._thread.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._server.shutdown()
        self._thread.join()
