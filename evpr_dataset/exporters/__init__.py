"""Exporters: a recording into the formats other event-camera tools read.

Each keeps every event of the recording and states its time unit:

==============  ===========================================================  ==============
exporter        layout                                                       time
==============  ===========================================================  ==============
``e2vid``       rpg_e2vid text (or a zip holding it): ``W H``, then          s, 6 decimals
                ``t x y p`` per line
``h5``          ``events/xs, ys`` int16, ``ts`` float64, ``ps`` bool;        s (float64)
                ``images/image%09d`` with attrs ``timestamp``, ``event_idx``
``frames``      ``frame_%010d.png``, ``timestamps.txt`` (one time per line),  s, 6 decimals
                ``images.txt`` (``t file``, the RPG dataset's index)
``ros2``        rosbag2 folder: ``<name>_0.mcap`` + ``metadata.yaml``          ns (ROS time)
``aedat4``      iniVation DV's AEDAT 4.0 (dv-processing's writer): events,       µs (Unix)
                frames, IMU (g, °/s), triggers
==============  ===========================================================  ==============

Only ``ros2`` keeps every channel (it copies the recording); ``aedat4`` keeps events,
frames with their exposure, IMU and the special events DV has triggers for.  The others
hold what their layout has room for: ``e2vid`` the events, ``h5`` events and frames,
``frames`` the frames; what else the recording holds (IMU, special events, GNSS fixes,
vehicle signals, camera calibration, exposure bounds ...) is named in the report's notes.

Times are Unix seconds by default (what ROS-based tools wrote: rpg_e2vid used the bag's
ROS time); ``time_origin="first"`` counts from the first event instead.  Float64 holds
Unix seconds to better than 0.25 µs, so reading any of these back and rounding to the
microsecond gives the recording's times exactly.

One module per format (:mod:`~evpr_dataset.exporters.e2vid`,
:mod:`~evpr_dataset.exporters.hdf5`, :mod:`~evpr_dataset.exporters.frames`,
:mod:`~evpr_dataset.exporters.ros2`, whose folder :mod:`~evpr_dataset.exporters.ros2bag`
writes, :mod:`~evpr_dataset.exporters.aedat4`); every output is written beside its place
and moved there only when complete (:mod:`evpr_dataset.atomic`), and every failure raises
:class:`ExporterError` with one line naming the problem and the fix.

Layering: exporters read recordings (:mod:`evpr_dataset.recording`) and nothing else of
the package's areas; the importers do not depend on them either.
"""

from evpr_dataset.exporters._common import ExporterError, ExportOutputExistsError, ExportReport
from evpr_dataset.exporters.aedat4 import export_aedat4
from evpr_dataset.exporters.e2vid import export_e2vid, format_event_lines
from evpr_dataset.exporters.frames import export_frames
from evpr_dataset.exporters.hdf5 import export_h5
from evpr_dataset.exporters.ros2 import export_ros2
from evpr_dataset.exporters.ros2bag import export_ros2_bag

__all__ = [
    "ExportOutputExistsError",
    "ExportReport",
    "ExporterError",
    "export_aedat4",
    "export_e2vid",
    "export_frames",
    "export_h5",
    "export_ros2",
    "export_ros2_bag",
    "format_event_lines",
]
