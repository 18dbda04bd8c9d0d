"""The workbench's web server: the page, its images and the landmark API, on 127.0.0.1.

Security model (the server holds a recording pair and writes two landmark files):

* It listens on ``127.0.0.1`` only, and answers only requests whose ``Host`` is that
  address (or ``localhost``) with its own port, so a web page elsewhere cannot reach it
  through a rebound DNS name.
* Every request but the page's static assets needs the access token, a random string
  made at start and printed with the URL: the page itself takes it from ``?token=``,
  the API from the ``X-Evpr-Token`` header.  A custom header cannot be sent
  cross-origin without a CORS preflight, which this server never grants; writes also
  refuse any ``Origin`` but its own and ``Sec-Fetch-Site`` other than ``same-origin``.
* No request names a file: the server reads the two recordings and the landmark files
  it was started with and its own packaged assets (a fixed list), nothing else.
* Responses forbid framing, sniffing, caching and cross-origin embedding.
"""

from __future__ import annotations

import hmac
import json
import secrets
import threading
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from types import TracebackType
from typing import Any
from urllib.parse import parse_qs, urlsplit

from evpr_dataset.annotation import match as match_mod
from evpr_dataset.annotation.starting import StartState
from evpr_dataset.annotation.traverse import DEFAULT_STEP_US
from evpr_dataset.annotation.workbench import ROLES, ConflictError, Workbench
from evpr_dataset.errors import AnnotationError

HOST = "127.0.0.1"
TOKEN_HEADER = "X-Evpr-Token"
MAX_BODY_BYTES = 4 << 20
"""Largest accepted request body: some 30,000 landmarks, far more than a traverse has."""

_STATIC = {
    "app.js": "text/javascript; charset=utf-8",
    "pairing.js": "text/javascript; charset=utf-8",
    "timeline.js": "text/javascript; charset=utf-8",
    "app.css": "text/css; charset=utf-8",
}
_SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob:; "
        "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Resource-Policy": "same-origin",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cache-Control": "no-store",
}


def _asset(name: str) -> bytes:
    return resources.files("evpr_dataset.annotation").joinpath("static", name).read_bytes()


@dataclass(frozen=True)
class ServerOptions:
    """How the page steps through a traverse without frames, and the request log."""

    step_us: int = DEFAULT_STEP_US
    log_requests: bool = False


class _HttpError(Exception):
    def __init__(self, status: HTTPStatus, message: str, body: dict[str, Any] | None = None):
        super().__init__(message)
        self.status = status
        self.body = body


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"
    server_version = "evpr-annotate"
    sys_version = ""

    # --- plumbing -------------------------------------------------------------------

    def log_message(self, format: str, *args: Any) -> None:
        """Log to stderr only when asked (the default log is one line per image)."""
        if self.server.options.log_requests:
            super().log_message(format, *args)

    def _send(self, status: HTTPStatus, body: bytes, content_type: str,
              headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        for key, value in (_SECURITY_HEADERS | (headers or {})).items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: HTTPStatus, obj: Any) -> None:
        self._send(status, json.dumps(obj).encode("utf-8"), "application/json")

    def _error(self, status: HTTPStatus, message: str, extra: dict[str, Any] | None = None) -> None:
        self._json(status, {"error": message, **(extra or {})})

    def _check_host(self) -> None:
        port = self.server.server_address[1]
        host = self.headers.get("Host", "")
        if host not in (f"{HOST}:{port}", f"localhost:{port}"):
            raise _HttpError(HTTPStatus.MISDIRECTED_REQUEST,
                             f"this server answers only http://{HOST}:{port}/, not {host!r}")

    def _check_token(self, given: str | None) -> None:
        if given is None or not hmac.compare_digest(given.encode(), self.server.token.encode()):
            raise _HttpError(HTTPStatus.FORBIDDEN, (
                "missing or wrong access token: open the URL that `evpr-dataset annotate` "
                "printed (it carries ?token=...)"))

    def _check_same_origin(self) -> None:
        port = self.server.server_address[1]
        origin = self.headers.get("Origin")
        if origin is not None and origin not in (f"http://{HOST}:{port}", f"http://localhost:{port}"):
            raise _HttpError(HTTPStatus.FORBIDDEN, f"cross-origin request from {origin} refused")
        site = self.headers.get("Sec-Fetch-Site")
        if site is not None and site not in ("same-origin", "none"):
            raise _HttpError(HTTPStatus.FORBIDDEN, f"{site} request refused")

    def _query(self) -> dict[str, str]:
        parsed = parse_qs(urlsplit(self.path).query, keep_blank_values=True)
        return {k: v[-1] for k, v in parsed.items()}

    def _dispatch(self, method: str) -> None:
        try:
            self._check_host()
            path = urlsplit(self.path).path
            if method in ("GET", "HEAD"):
                self._get(path)
            elif method == "PUT":
                self._check_same_origin()
                self._check_token(self.headers.get(TOKEN_HEADER))
                self._put(path)
            else:
                raise _HttpError(HTTPStatus.METHOD_NOT_ALLOWED, f"{method} is not supported")
        except _HttpError as exc:
            self._error(exc.status, str(exc), exc.body)
        except ConflictError as exc:
            self._error(HTTPStatus.CONFLICT, str(exc), {"current": exc.current})
        except AnnotationError as exc:
            self._error(HTTPStatus.BAD_REQUEST, str(exc))

    def do_GET(self) -> None:
        """Serve the page, its assets and the read-only API."""
        self._dispatch("GET")

    def do_HEAD(self) -> None:
        """Like GET, without a body."""
        self._dispatch("HEAD")

    def do_PUT(self) -> None:
        """Save landmarks."""
        self._dispatch("PUT")

    def do_POST(self) -> None:
        """Refused: nothing is created by POST."""
        self._dispatch("POST")

    def do_DELETE(self) -> None:
        """Refused."""
        self._dispatch("DELETE")

    def do_OPTIONS(self) -> None:
        """Refused: no CORS preflight is ever granted."""
        self._dispatch("OPTIONS")

    # --- routes ---------------------------------------------------------------------

    def _bench(self) -> Workbench:
        bench = self.server.bench
        if bench is None:
            starting = self.server.starting
            raise _HttpError(HTTPStatus.SERVICE_UNAVAILABLE,
                             "the recordings are being indexed (once); the page opens when "
                             "they are ready",
                             {"starting": starting.snapshot() if starting else {"tasks": []}})
        return bench

    def _get(self, path: str) -> None:
        if path == "/":
            self._check_token(self._query().get("token"))
            self._send(HTTPStatus.OK, _asset("index.html"), "text/html; charset=utf-8")
            return
        if path == "/favicon.ico":
            self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
            return
        if path.startswith("/static/"):
            name = path.removeprefix("/static/")
            if name not in _STATIC:
                raise _HttpError(HTTPStatus.NOT_FOUND, f"no asset {name!r}")
            self._send(HTTPStatus.OK, _asset(name), _STATIC[name])
            return
        if not path.startswith("/api/"):
            raise _HttpError(HTTPStatus.NOT_FOUND, f"nothing at {path}")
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
            raise _HttpError(HTTPStatus.NOT_FOUND, f"nothing at {path}")

    def _put(self, path: str) -> None:
        if path != "/api/landmarks":
            raise _HttpError(HTTPStatus.NOT_FOUND, f"nothing to write at {path}")
        ctype = self.headers.get("Content-Type", "").split(";")[0].strip()
        if ctype != "application/json":
            raise _HttpError(HTTPStatus.UNSUPPORTED_MEDIA_TYPE,
                             f"send application/json, not {ctype or 'no content type'}")
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            raise _HttpError(HTTPStatus.LENGTH_REQUIRED, "Content-Length is required") from None
        if length < 0 or length > MAX_BODY_BYTES:
            raise _HttpError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                             f"body of {length} bytes exceeds {MAX_BODY_BYTES} bytes")
        raw = self.rfile.read(length)
        try:
            body = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise _HttpError(HTTPStatus.BAD_REQUEST, f"body is not JSON: {exc}") from None
        if not isinstance(body, dict):
            raise _HttpError(HTTPStatus.BAD_REQUEST, "body must be a JSON object")
        base = body.get("base_revision")
        if isinstance(base, bool) or not isinstance(base, int):
            raise _HttpError(HTTPStatus.BAD_REQUEST,
                             f"base_revision must be an integer, got {base!r}")
        meta = body.get("meta")
        if meta is not None and not isinstance(meta, dict):
            raise _HttpError(HTTPStatus.BAD_REQUEST, "meta must be a JSON object")
        snapshot = self._bench().update(base, {r: body.get(r) for r in ROLES if r in body},
                                            meta)
        self._json(HTTPStatus.OK, snapshot)


def _role(q: dict[str, str]) -> str:
    role = q.get("traverse", "")
    if role not in ROLES:
        raise _HttpError(HTTPStatus.BAD_REQUEST, f"traverse={role!r}: use query or reference")
    return role


def _int(q: dict[str, str], key: str) -> int:
    try:
        return int(q[key])
    except (KeyError, ValueError):
        raise _HttpError(HTTPStatus.BAD_REQUEST,
                         f"{key} must be an integer number of µs, got {q.get(key)!r}") from None


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = False

    def __init__(self, port: int, bench: Workbench | None, options: ServerOptions,
                 token: str, starting: StartState | None) -> None:
        super().__init__((HOST, port), _Handler)
        self.bench = bench
        self.options = options
        self.token = token
        self.starting = starting


class AnnotationServer:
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
        if not 0 <= port <= 65535:
            raise AnnotationError(f"port {port} is not a TCP port (0..65535; 0 picks a free one)")
        self.token = token or secrets.token_urlsafe(32)
        try:
            self._server = _Server(port, bench, options or ServerOptions(), self.token,
                                   starting)
        except OSError as exc:
            raise AnnotationError(
                f"cannot listen on {HOST}:{port}: {exc.strerror or exc}; pick another --port "
                "or 0 for a free one") from exc
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The port listened on."""
        return int(self._server.server_address[1])

    @property
    def base_url(self) -> str:
        """``http://127.0.0.1:PORT``."""
        return f"http://{HOST}:{self.port}"

    @property
    def url(self) -> str:
        """The page's address, token included: the one URL to open."""
        return f"{self.base_url}/?token={self.token}"

    def attach(self, bench: Workbench) -> None:
        """Serve ``bench`` from now on (the start is over)."""
        self._server.bench = bench

    def serve_forever(self) -> None:
        """Serve until :meth:`shutdown` or an interrupt."""
        self._server.serve_forever(poll_interval=0.1)

    def start(self) -> None:
        """Serve from a daemon thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self.serve_forever, name="evpr-annotate",
                                            daemon=True)
            self._thread.start()

    def serve_while(self) -> _Serving:
        """Serve from a daemon thread for a ``with`` block (the start, while indexing)."""
        return _Serving(self._server)

    def shutdown(self) -> None:
        """Stop serving and close the socket (idempotent)."""
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join()
            self._thread = None
        self._server.server_close()

    def __enter__(self) -> AnnotationServer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.shutdown()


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
