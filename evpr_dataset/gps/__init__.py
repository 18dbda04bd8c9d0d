"""GPS receivers logged into a recording: NMEA from a serial port or gpsd, fixes, clock fit.

See :mod:`~evpr_dataset.gps.logger` (``record --gps``), :mod:`~evpr_dataset.gps.sources`
(the URLs), :mod:`~evpr_dataset.gps.sentences` (sentences and fixes) and
:mod:`~evpr_dataset.gps.clock` (GPS time against the host clock).
"""

from evpr_dataset.gps.clock import ClockFit, fit_clock, fit_sentences
from evpr_dataset.gps.logger import GPS_METADATA, GpsLogger, GpsState, GpsStatsSink
from evpr_dataset.gps.sources import GpsUrl, parse_gps_url

__all__ = [
    "GPS_METADATA",
    "ClockFit",
    "GpsLogger",
    "GpsState",
    "GpsStatsSink",
    "GpsUrl",
    "fit_clock",
    "fit_sentences",
    "parse_gps_url",
]
