"""Importers: existing event-camera data into recordings (streaming, with its metadata).

* :func:`import_bag` — ROS 1 bags (rpg_dvs_ros, Brisbane-Event-VPR) and rosbag2 folders;
* :func:`import_ddd17` — DDD-17 / DDD-20 raw HDF5 recordings;
* :func:`import_aedat4` — AEDAT 4.0 files of iniVation's DV software (via dv-processing);
* :func:`import_text` — the rpg / E2VID ``t x y p`` text, zip and dataset-folder layouts;
* :func:`import_parquet` — parquet event tables (``t`` µs, ``x``, ``y``, ``p``; via pyarrow).

The exporters, which write recordings in other tools' formats, are
:mod:`evpr_dataset.exporters`.

Every failure raises :class:`ImporterError` with one line naming the problem and the fix;
a failed import leaves no output behind.
"""

from evpr_dataset.importers.aedat4 import import_aedat4
from evpr_dataset.importers.common import (
    EventOrderer,
    ImporterError,
    ImportOutputExistsError,
    ImportReport,
    parse_sensor_size,
)
from evpr_dataset.importers.ddd17 import import_ddd17
from evpr_dataset.importers.parquet import import_parquet
from evpr_dataset.importers.rosbag import import_bag
from evpr_dataset.importers.text import import_text

__all__ = [
    "EventOrderer",
    "ImportOutputExistsError",
    "ImportReport",
    "ImporterError",
    "import_aedat4",
    "import_bag",
    "import_ddd17",
    "import_parquet",
    "import_text",
    "parse_sensor_size",
]
