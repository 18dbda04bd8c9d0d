"""Importers of existing event-camera data and exporters to the formats other tools read.

Importers (each writes one recording, streaming, with the source's metadata):

* :func:`import_bag` — ROS 1 bags (rpg_dvs_ros, Brisbane-Event-VPR) and rosbag2 folders;
* :func:`import_ddd17` — DDD-17 / DDD-20 raw HDF5 recordings;
* :func:`import_aedat4` — AEDAT 4.0 files of iniVation's DV software (via dv-processing);
* :func:`import_text` — the rpg / E2VID ``t x y p`` text, zip and dataset-folder layouts.

Exporters (each keeps every event and states its time unit):

* :func:`export_e2vid` — E2VID text or zip (``W H`` header, ``t x y p``, t in seconds);
* :func:`export_h5` — the ``events/{xs,ys,ts,ps}`` + ``images/`` HDF5 layout;
* :func:`export_frames` — PNG frames with ``timestamps.txt`` (seconds);
* :func:`export_ros2` — the rosbag2 folder (``metadata.yaml`` + MCAP).

Every failure raises :class:`ImporterError` with one line naming the problem and the fix;
a failed import leaves no output behind.
"""

from evpr_dataset.importers.aedat4 import import_aedat4
from evpr_dataset.importers.common import (
    EventOrderer,
    ExportReport,
    ImporterError,
    ImportOutputExistsError,
    ImportReport,
    parse_sensor_size,
)
from evpr_dataset.importers.ddd17 import import_ddd17
from evpr_dataset.importers.exporters import export_e2vid, export_frames, export_h5, export_ros2
from evpr_dataset.importers.rosbag import import_bag
from evpr_dataset.importers.text import import_text

__all__ = [
    "EventOrderer",
    "ExportReport",
    "ImportOutputExistsError",
    "ImportReport",
    "ImporterError",
    "export_e2vid",
    "export_frames",
    "export_h5",
    "export_ros2",
    "import_aedat4",
    "import_bag",
    "import_ddd17",
    "import_text",
    "parse_sensor_size",
]
