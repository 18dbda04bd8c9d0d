"""GPS tracks from recordings made with ``record --gps``, on the recording's clock.

The recording holds the receiver's sentences (``/gps/nmea``, each stamped with its host
receive time) and the GPS-to-host clock fit (``evpr.gps`` metadata).  The track is
parsed from the sentences by the NMEA log reader (:func:`~evpr_dataset.groundtruth.parse_nmea`:
the same rules as for a log file), in GPS (UTC) time, then moved onto the host clock by
the fit; a recording without the fit (its writer was killed and it was recovered) gets
one fitted from the stamped sentences themselves.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path

from evpr_dataset.errors import AnnotationError, RecordingError
from evpr_dataset.gps.clock import ClockFit, fit_sentences
from evpr_dataset.gps.logger import GPS_METADATA
from evpr_dataset.groundtruth.nmea import GpsTrack, NmeaReport, parse_nmea
from evpr_dataset.recording import RecordingReader

MCAP_MAGIC = b"\x89MCAP"


def is_recording(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a recording (an MCAP file, a split set's folder), not a text log."""
    if Path(path).is_dir():  # a text log is one file; a folder can only be a recording set
        return True
    try:
        with open(path, "rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def recorded_track(path: str | os.PathLike[str], *, date: _dt.date | None = None,
                   ) -> tuple[GpsTrack, NmeaReport, ClockFit]:
    """Return a recording's GPS track on its own clock, the parse report and the clock fit.

    Raises:
        AnnotationError: the recording cannot be read, holds no GPS sentences, or none
            of them gives the GPS time.

    """
    p = Path(path)
    try:
        with RecordingReader(p) as reader:
            sentences = reader.read_nmea()
            meta = reader.metadata.get(GPS_METADATA) or {}
    except RecordingError as exc:
        raise AnnotationError(f"cannot read recording {p}: {exc}") from exc
    if not sentences:
        raise AnnotationError(f"recording {p} holds no GPS sentences (/gps/nmea); record with "
                              "--gps, or pass the receiver's NMEA log instead")
    clock = meta.get("clock")
    fit = ClockFit.from_dict(clock) if isinstance(clock, dict) else fit_sentences(sentences)
    if fit is None:
        raise AnnotationError(f"recording {p}: none of its {len(sentences)} GPS sentences gives "
                              "the date and time (RMC or ZDA), so GPS time cannot be placed on "
                              "the recording's clock")
    track, report = parse_nmea("\n".join(s for _t, s in sentences), date=date, source=str(p))
    return fit.apply(track), report, fit
