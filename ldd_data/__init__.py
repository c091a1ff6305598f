"""ldd_data: demonstrations from their native formats into one action-free trajectory format."""
from .backends import open_dataset as open  # noqa: A001 (the public name: ldd_data.open)
from .format import (FORMAT_VERSION, DatasetError, Episode, FieldSpec, Provenance, SchemaError,
                     TrajectoryWriter, WriterError)
from .format.dataset import Dataset
from .format.files import sha256_file
from .format.reader import LocalDataset
from .version import __version__

__all__ = ["FORMAT_VERSION", "Dataset", "DatasetError", "Episode", "FieldSpec", "LocalDataset", "Provenance",
           "SchemaError", "TrajectoryWriter", "WriterError", "open", "sha256_file", "__version__"]
