"""The recorder's live view: a page on 127.0.0.1 showing what the camera sees while recording.

:class:`LiveView` rides along :func:`evpr_dataset.davis.capture` (``observers=[view]``,
``on_status=view.on_status``); :class:`LiveViewServer` serves it to a browser.
"""

from evpr_dataset.liveview.server import LiveViewError, LiveViewServer, ViewHookup, record_view
from evpr_dataset.liveview.view import MAX_EVENTS_PER_BATCH, LiveView, Snapshot, gps_fields

__all__ = ["MAX_EVENTS_PER_BATCH", "LiveView", "LiveViewError", "LiveViewServer", "Snapshot",
           "ViewHookup", "gps_fields", "record_view"]
