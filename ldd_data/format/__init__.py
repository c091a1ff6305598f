"""The contract: schema, manifest, writer and reader of the unified trajectory format."""
from .files import DatasetError
from .schema import FORMAT_VERSION, Episode, FieldSpec, Provenance, SchemaError
from .writer import TrajectoryWriter, WriterError

__all__ = ["FORMAT_VERSION", "DatasetError", "Episode", "FieldSpec", "Provenance", "SchemaError",
           "TrajectoryWriter", "WriterError"]
