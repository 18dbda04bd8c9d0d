"""A web page served to this machine only: the security model the browser pages share.

The annotation workbench and the recorder's live view both serve a page on
``127.0.0.1``; both hold something worth protecting (landmark files, a running
recording), so both use the one model defined here:

* The server listens on ``127.0.0.1`` only, and answers only requests whose ``Host`` is
  that address (or ``localhost``) with its own port, so a web page elsewhere cannot reach
  it through a rebound DNS name.
* Every request but the page's static assets needs the access token, a random string
  made at start and printed with the URL: the page itself takes it from ``?token=``,
  the API from the ``X-Evpr-Token`` header.  A custom header cannot be sent
  cross-origin without a CORS preflight, which these servers never grant; writes also
  refuse any ``Origin`` but the server's own and ``Sec-Fetch-Site`` other than
  ``same-origin`` (:meth:`LocalHandler._check_same_origin`).
* Responses forbid framing, sniffing, caching and cross-origin embedding
  (:data:`SECURITY_HEADERS`).

Each page subclasses :class:`LocalHandler` (its routes), :class:`LocalHTTPServer` (what
the handlers read) and :class:`LocalService` (start, stop, the URL to open).
"""

from __future__ import annotations

import hmac
import json
import secrets
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from types import TracebackType
from typing import Any, Self
from urllib.parse import parse_qs, urlsplit

HOST = "127.0.0.1"
TOKEN_HEADER = "X-Evpr-Token"

SECURITY_HEADERS = {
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
"""Sent with every response (a route may override ``Cache-Control``)."""


class HttpError(Exception):
    """A request refused: answered with ``status`` and a JSON ``{"error": message}``."""

    def __init__(self, status: HTTPStatus, message: str, body: dict[str, Any] | None = None):
        super().__init__(message)
        self.status = status
        self.body = body


class LocalHTTPServer(ThreadingHTTPServer):
    """A threading HTTP server on :data:`HOST` that knows its token and its command.

    ``command`` names the command that printed the URL, for the wrong-token message.
    """

    daemon_threads = True
    allow_reuse_address = False

    def __init__(self, port: int, handler: type[LocalHandler], *, token: str, command: str,
                 log_requests: bool = False) -> None:
        super().__init__((HOST, port), handler)
        self.token = token
        self.command = command
        self.log_requests = log_requests


class LocalHandler(BaseHTTPRequestHandler):
    """The checks and replies every page's handler shares; subclasses add the routes."""

    server: LocalHTTPServer
    protocol_version = "HTTP/1.1"
    sys_version = ""

    def log_message(self, format: str, *args: Any) -> None:
        """Log to stderr only when asked (the default log is one line per request)."""
        if self.server.log_requests:
            super().log_message(format, *args)

    def _send(self, status: HTTPStatus, body: bytes, content_type: str,
              headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        for key, value in (SECURITY_HEADERS | (headers or {})).items():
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
            raise HttpError(HTTPStatus.MISDIRECTED_REQUEST,
                            f"this server answers only http://{HOST}:{port}/, not {host!r}")

    def _check_token(self, given: str | None) -> None:
        if given is None or not hmac.compare_digest(given.encode(), self.server.token.encode()):
            raise HttpError(HTTPStatus.FORBIDDEN, (
                f"missing or wrong access token: open the URL that `{self.server.command}` "
                "printed (it carries ?token=...)"))

    def _check_same_origin(self) -> None:
        port = self.server.server_address[1]
        origin = self.headers.get("Origin")
        if origin is not None and origin not in (f"http://{HOST}:{port}", f"http://localhost:{port}"):
            raise HttpError(HTTPStatus.FORBIDDEN, f"cross-origin request from {origin} refused")
        site = self.headers.get("Sec-Fetch-Site")
        if site is not None and site not in ("same-origin", "none"):
            raise HttpError(HTTPStatus.FORBIDDEN, f"{site} request refused")

    def _query(self) -> dict[str, str]:
        parsed = parse_qs(urlsplit(self.path).query, keep_blank_values=True)
        return {k: v[-1] for k, v in parsed.items()}

    def _serve_page(self, path: str, package: str, static: dict[str, str]) -> bool:
        """Answer ``/`` (the page, token in the query), the favicon and ``/static/NAME``.

        The files are ``package``'s ``static/`` resources; ``static`` maps each name that may
        be served to its content type.  Returns False for any other path (the API's).
        """
        def asset(name: str) -> bytes:
            return resources.files(package).joinpath("static", name).read_bytes()

        if path == "/":
            self._check_token(self._query().get("token"))
            self._send(HTTPStatus.OK, asset("index.html"), "text/html; charset=utf-8")
            return True
        if path == "/favicon.ico":
            self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
            return True
        if path.startswith("/static/"):
            name = path.removeprefix("/static/")
            if name not in static:
                raise HttpError(HTTPStatus.NOT_FOUND, f"no asset {name!r}")
            self._send(HTTPStatus.OK, asset(name), static[name])
            return True
        return False

    def _route(self, method: str, path: str) -> None:
        """Answer one request whose ``Host`` was checked (subclasses: their routes)."""
        raise HttpError(HTTPStatus.METHOD_NOT_ALLOWED, f"{method} is not supported")

    def _dispatch(self, method: str) -> None:
        try:
            self._check_host()
            self._route(method, urlsplit(self.path).path)
        except HttpError as exc:
            self._error(exc.status, str(exc), exc.body)

    def do_GET(self) -> None:
        """Serve the page, its assets and the read-only API."""
        self._dispatch("GET")

    def do_HEAD(self) -> None:
        """Like GET, without a body."""
        self._dispatch("HEAD")

    def do_PUT(self) -> None:
        """Write (where a page's routes allow it)."""
        self._dispatch("PUT")

    def do_POST(self) -> None:
        """Refused unless a page's routes take it."""
        self._dispatch("POST")

    def do_DELETE(self) -> None:
        """Refused unless a page's routes take it."""
        self._dispatch("DELETE")

    def do_OPTIONS(self) -> None:
        """Refused: no CORS preflight is ever granted."""
        self._dispatch("OPTIONS")


class LocalService:
    """A :class:`LocalHTTPServer` started and stopped: the base of each page's server.

    Use as a context manager; :meth:`serve_forever` blocks, :meth:`start` serves from a
    background thread.

    Args:
        bind: makes the server on a port with a token (raises ``OSError`` if it cannot).
        port: TCP port; 0 picks a free one.
        token: the access token (a fresh random one by default).
        error: the exception raised when the port is invalid or cannot be bound.
        thread_name: the name of :meth:`start`'s thread.
        port_option: the command-line option that sets the port (for the bind error).

    """

    def __init__(self, bind: Callable[[int, str], LocalHTTPServer], *, port: int,
                 token: str | None, error: Callable[[str], Exception],
                 thread_name: str, port_option: str = "--port") -> None:
        if not 0 <= port <= 65535:
            raise error(f"port {port} is not a TCP port (0..65535; 0 picks a free one)")
        self.token = token or secrets.token_urlsafe(32)
        try:
            self._server = bind(port, self.token)
        except OSError as exc:
            raise error(
                f"cannot listen on {HOST}:{port}: {exc.strerror or exc}; pick another "
                f"{port_option} or 0 for a free one") from exc
        self._thread: threading.Thread | None = None
        self._thread_name = thread_name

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

    def serve_forever(self) -> None:
        """Serve until :meth:`shutdown` or an interrupt."""
        self._server.serve_forever(poll_interval=0.1)

    def start(self) -> None:
        """Serve from a daemon thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self.serve_forever, name=self._thread_name,
                                            daemon=True)
            self._thread.start()

    def shutdown(self) -> None:
        """Stop serving and close the socket (idempotent)."""
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join()
            self._thread = None
        self._server.server_close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.shutdown()
