"""ldd_data: demonstrations from their native formats into one action-free trajectory format."""
__version__ = "0.1.0"

from .format import (FORMAT_VERSION, DatasetError, Episode, FieldSpec, Provenance, SchemaError,  # noqa: E402
                     TrajectoryWriter, WriterError)
from .format.reader import Dataset, LocalDataset, open_dataset as open  # noqa: E402,A001

__all__ = ["FORMAT_VERSION", "Dataset", "DatasetError", "Episode", "FieldSpec", "LocalDataset", "Provenance",
           "SchemaError", "TrajectoryWriter", "WriterError", "open", "__version__"]
