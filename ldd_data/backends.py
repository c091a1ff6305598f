"""Opening a dataset wherever it is: the one place that chooses a backend.

A native directory (``manifest.json``) opens as ``LocalDataset``; an exported Hub folder
(``ldd_manifest.json``) or a Hub repo id (``owner/name``, fetched into the Hugging Face cache)
opens as ``HubDataset``. Its own module so that the backends need not know each other (the reader
used to import the Hub module to do this). Named ``backends`` rather than ``open`` because the
package exports this function as ``ldd_data.open``, which a submodule of that name would shadow.
"""
from __future__ import annotations

from pathlib import Path

from .format.dataset import Dataset
from .format.files import DatasetError
from .format.manifest import MANIFEST
from .format.reader import LocalDataset
from .hub import EXPORT_MANIFEST, HubDataset, resolve_repo

__all__ = ["open_dataset"]


def open_dataset(path_or_repo_id: str | Path, revision: str | None = None) -> Dataset:
    """Open a native dataset directory, an exported Hub folder, or a Hub repo id (``revision``:
    the Hub revision to fetch; ignored for local folders)."""
    p = Path(path_or_repo_id)
    if (p / MANIFEST).exists():
        return LocalDataset(p)
    if (p / EXPORT_MANIFEST).exists():
        return HubDataset(p)
    if p.exists():
        raise DatasetError(f"{p}: neither a dataset ({MANIFEST}) nor an exported folder ({EXPORT_MANIFEST})")
    return HubDataset(resolve_repo(str(path_or_repo_id), revision))
