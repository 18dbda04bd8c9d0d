"""Device URLs: which camera to open, and the registry of schemes that open them.

``usb://`` opens the first DAVIS346 on the bus and ``usb://SERIAL`` the one with that
serial number (registered here); ``mock://?scene=...&seed=...`` opens a mocked camera once
:mod:`evpr_dataset.mock` is imported, which registers that scheme with
:func:`register_url_scheme`.  Other packages can register their own schemes the same way.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import unquote, urlsplit

from evpr_dataset.davis.device import MAX_TRANSFERS, Davis346
from evpr_dataset.davis.errors import DeviceUrlError
from evpr_dataset.davis.transport import UsbTransport


@dataclass(frozen=True)
class DeviceUrl:
    """A parsed device URL: ``scheme://target?key=value&...``."""

    scheme: str
    target: str
    options: dict[str, str]
    text: str


Opener = Callable[[DeviceUrl, dict[str, Any]], Davis346]
"""A scheme's opener: ``opener(url, options)`` opens the camera ``url`` names."""
_SCHEMES: dict[str, Opener] = {}


def parse_device_url(url: str) -> DeviceUrl:
    """Split a device URL; raise :class:`DeviceUrlError` showing the accepted forms."""
    forms = ("usb:// (first camera), usb://SERIAL, mock://?scene=bars&seed=1&rate=1e6")
    if "://" not in url:
        raise DeviceUrlError(f"device URL {url!r} has no scheme; use {forms}")
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if not scheme:
        raise DeviceUrlError(f"device URL {url!r} has no scheme; use {forms}")
    target = (parts.netloc + parts.path).strip("/")
    options: dict[str, str] = {}
    # Split by hand rather than with parse_qsl, which reads '+' as a space: rates are
    # written like rate=1.2e+07.
    for pair in filter(None, parts.query.split("&")):
        key, eq, value = pair.partition("=")
        if not key or not eq:
            raise DeviceUrlError(f"device URL {url!r} has a malformed query part {pair!r}; "
                                 "write key=value pairs joined by '&'")
        key, value = unquote(key), unquote(value)
        if key in options:
            raise DeviceUrlError(f"device URL {url!r} repeats option {key!r}")
        options[key] = value
    return DeviceUrl(scheme, target, options, url)


def register_url_scheme(scheme: str, opener: Opener) -> None:
    """Let :func:`open_device` open ``scheme://`` URLs with ``opener(url, options)``."""
    _SCHEMES[scheme.lower()] = opener


def url_schemes() -> list[str]:
    """Schemes :func:`open_device` can open."""
    return sorted(_SCHEMES)


def open_device(url: str = "usb://", **options: Any) -> Davis346:
    """Open the camera named by a device URL.

    ``usb://`` opens the first DAVIS346, ``usb://SERIAL`` the one with that serial number;
    ``mock://?...`` a mocked camera once :mod:`evpr_dataset.mock` is imported (which
    registers the scheme).  Keyword options go to :class:`Davis346` (``host_clock_us``,
    ``queue_transfers``, ...) or to the scheme's opener (``backend`` for ``usb://``,
    ``realtime`` for ``mock://``).
    """
    parsed = parse_device_url(url)
    opener = _SCHEMES.get(parsed.scheme)
    if opener is None:
        hint = "; import evpr_dataset.mock to enable mock://" if parsed.scheme == "mock" else ""
        raise DeviceUrlError(f"unknown device URL scheme {parsed.scheme!r} in {url!r}; known: "
                             f"{', '.join(url_schemes())}{hint}")
    return opener(parsed, dict(options))


def take_transfers(url: DeviceUrl, options: dict[str, Any]) -> DeviceUrl:
    """Move a URL's ``transfers=N`` (bulk transfers in flight) into ``options``.

    Returns the URL without it.  Every scheme takes it: ``usb://?transfers=1`` reads one
    transfer at a time, as pyusb's synchronous reads do.
    """
    text = url.options.get("transfers")
    if text is None:
        return url
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= MAX_TRANSFERS:
        raise DeviceUrlError(f"transfers={text!r} in {url.text!r} must be a whole number from "
                             f"1 to {MAX_TRANSFERS} (bulk transfers kept in flight)")
    options.setdefault("transfers", value)
    rest = {key: v for key, v in url.options.items() if key != "transfers"}
    return dataclasses.replace(url, options=rest)


def _open_usb(url: DeviceUrl, options: dict[str, Any]) -> Davis346:
    url = take_transfers(url, options)
    if url.options:
        raise DeviceUrlError(f"usb:// URLs take only transfers=N, got {sorted(url.options)}; "
                             "use usb://, usb://SERIAL or usb://SERIAL?transfers=N")
    backend = options.pop("backend", None)
    options.pop("realtime", None)
    transport = UsbTransport.open(url.target or None, backend=backend)
    return Davis346(transport, url=url.text, **options)


register_url_scheme("usb", _open_usb)


__all__ = ["DeviceUrl", "Opener", "open_device", "parse_device_url", "register_url_scheme",
           "take_transfers", "url_schemes"]
