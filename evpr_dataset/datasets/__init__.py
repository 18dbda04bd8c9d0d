"""Published datasets: what their files are, where they come from, and how to prepare them.

:mod:`~evpr_dataset.datasets.catalog` describes a dataset's files, checksums and time
offsets as data (the packaged Brisbane-Event-VPR catalog, or one a user writes).
"""

from evpr_dataset.datasets.catalog import (
    Catalog,
    CatalogError,
    DatasetFile,
    TraverseEntry,
    load_catalog,
    parse_catalog,
)

__all__ = ["Catalog", "CatalogError", "DatasetFile", "TraverseEntry", "load_catalog",
           "parse_catalog"]
