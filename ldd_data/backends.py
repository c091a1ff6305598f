"""Opening a dataset wherever it is: the one place that chooses a backend.

A native directory (``manifest.json``) opens as ``LocalDataset``; an exported Hub folder
(``ldd_manifest.json``) or a Hub repo id (``owner/name``, fetched into the Hugging Face cache)
opens as ``HubDataset``. Its own module so that the backends need not know each other (the reader
used to import the Hub module to do this). Named ``backends`` rather than ``open`` because the
package exports this function as ``ldd_data.open``, which a submodule of that name would shadow.

Which one a string names (:func:`local_reason`): a string that names an existing path, starts with
``.``, ``/`` or ``~``, whose first component exists here (``data/rtfm-held-out`` where ``data/``
exists), or that is not of the ``owner/name`` shape is a local path; only an ``owner/name`` that is
none of those is tried as a Hub repo id. A mistyped local path must never become a network call
and a page of traceback: every failure is one :class:`DatasetError` line that says which was tried.
"""
from __future__ import annotations

from pathlib import Path

from .format.dataset import Dataset
from .format.files import DatasetError
from .format.labels import open_labels
from .format.manifest import MANIFEST
from .format.reader import LocalDataset
from .hub import EXPORT_MANIFEST, REPO_ID_RE, HubDataset, resolve_repo

__all__ = ["is_hub_id", "local_reason", "missing_path", "open_dataset"]


def local_reason(name: str | Path) -> str | None:
    """Why ``name`` is a local path (a few words for the error message), or None when it has the
    shape of a Hub repo id and nothing local of that name exists."""
    s = str(name)
    p = Path(s).expanduser()
    if p.exists():
        return "it exists here"
    if s.startswith((".", "/", "~")):
        return f"it starts with {s[0]!r}"
    first = Path(s).parts[0] if Path(s).parts else s
    if "/" in s and Path(first).expanduser().exists():
        return f"{first}/ exists here"
    if not REPO_ID_RE.match(s):
        return "it is not of the form owner/name"
    return None


def is_hub_id(name: str | Path) -> bool:
    """True when ``name`` would be tried as a Hub repo id (the rule in the module docstring)."""
    return local_reason(name) is None


def missing_path(name: str | Path, why: str | None = None) -> DatasetError:
    """The one-line error for a local path that holds no dataset."""
    why = why or local_reason(name) or "it was given as one"
    return DatasetError(f"{name}: no such dataset directory (tried as a local path because {why}; "
                        f"only an 'owner/name' that is not a local path is tried as a Hub repo id)")


def open_dataset(path_or_repo_id: str | Path, revision: str | None = None,
                 labels: str | None = None) -> Dataset:
    """Open a native dataset directory, an exported Hub folder, or a Hub repo id (``revision``:
    the Hub revision to fetch; ignored for local folders). ``labels``: read the actions of that
    label set (``format/labels.py``; ``action_source`` ``pseudo:NAME``)."""
    if labels is not None:
        return open_labels(open_dataset(path_or_repo_id, revision), labels)
    p = Path(path_or_repo_id).expanduser()
    if (p / MANIFEST).exists():
        return LocalDataset(p)
    if (p / EXPORT_MANIFEST).exists():
        return HubDataset(p)
    if p.exists():
        raise DatasetError(f"{p}: neither a dataset ({MANIFEST}) nor an exported folder ({EXPORT_MANIFEST})")
    why = local_reason(path_or_repo_id)
    if why is not None:
        raise missing_path(path_or_repo_id, why)
    return HubDataset(resolve_repo(str(path_or_repo_id), revision))
