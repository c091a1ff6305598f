"""Two dense-array files of a dataset swapped (issue 11, item 5): the reader refuses, naming the
file, instead of returning one field's data as another's. Checked when a shard's array is first
opened: file sizes against the manifest, shape and data type in zarr.json against the field spec."""
import json
import os

import numpy as np
import pytest

import ldd_data
from ldd_data import DatasetError, Episode, FieldSpec, TrajectoryWriter

FIELDS = [FieldSpec("glyphs", "uint8", (6, 7)), FieldSpec("colors", "uint8", (6, 7))]
CHUNK = "c/0/0/0"


@pytest.fixture
def dataset(tmp_path):
    """Two shards (3 and 5 steps) of two fields with the same shape, type and codec."""
    rng = np.random.default_rng(0)
    path = tmp_path / "ds"
    # zstd: it compresses the constant field's 126-byte chunk; Blosc stores chunks under 128 bytes
    # as they are, so both files would have one size, which no size check tells apart
    with TrajectoryWriter(path, fields=FIELDS, codec="zstd") as w:
        for n in (3, 5):
            w.add_episode(Episode(steps={"glyphs": rng.integers(0, 255, (n, 6, 7), np.uint8),
                                         "colors": np.full((n, 6, 7), 7, np.uint8)}, source="t"))
            w.commit()
    return path


def _arrays(path, shard):
    return path / "shards" / f"{shard:06d}" / "arrays.zarr"


def _swap(a, b):
    tmp = a.with_name(a.name + ".swap")
    os.replace(a, tmp)
    os.replace(b, a)
    os.replace(tmp, b)


def test_two_fields_chunk_files_swapped(dataset):
    assert (ldd_data.open(dataset).episode(0)["colors"] == 7).all()  # before
    z = _arrays(dataset, 0)
    _swap(z / "glyphs" / CHUNK, z / "colors" / CHUNK)
    ds = ldd_data.open(dataset)
    with pytest.raises(DatasetError,
                       match=r"arrays.zarr/(glyphs|colors)/c/0/0/0: \d+ bytes, the manifest says"):
        ds.episode(0)
    with pytest.raises(DatasetError, match=r"arrays.zarr/colors/c/0/0/0: \d+ bytes, the manifest says"):
        ds.steps(0, 3, fields=["colors"])
    batch = {"colors": np.zeros((3, 6, 7), np.uint8)}
    with pytest.raises(DatasetError, match=r"colors/c/0/0/0: \d+ bytes"):
        ds.read_into(0, 3, batch)
    assert (ldd_data.open(dataset).episode(1)["colors"] == 7).all()  # the other shard still reads


def test_one_fields_arrays_of_two_shards_swapped(dataset):
    a, b = _arrays(dataset, 0) / "glyphs", _arrays(dataset, 1) / "glyphs"
    _swap(a, b)
    with pytest.raises(DatasetError,
                       match=r"shards/00000[01]/arrays.zarr/glyphs/\S+: \d+ bytes, the manifest"):
        ldd_data.open(dataset).episode(0)


def test_zarr_json_checked_against_the_field_spec(dataset):
    # The swap above with the manifest's sizes rewritten to match (a tool that "repaired" it):
    # the sizes now agree, the declared shape does not.
    a, b = _arrays(dataset, 0) / "glyphs", _arrays(dataset, 1) / "glyphs"
    _swap(a, b)
    m = json.loads((dataset / "manifest.json").read_text())
    for rel in m["files"]:
        if "/arrays.zarr/glyphs/" in rel:
            m["files"][rel]["bytes"] = (dataset / rel).stat().st_size
    (dataset / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"000000/arrays.zarr/glyphs/zarr.json: declares shape and type "
                                           r"\(\[5, 6, 7\], 'uint8'\), "
                                           r"field 'glyphs' of shard 0 is \(\[3, 6, 7\]"):
        ldd_data.open(dataset).episode(0)
    meta = _arrays(dataset, 0) / "colors" / "zarr.json"
    j = json.loads(meta.read_text())
    j["data_type"] = "int8"
    meta.write_text(json.dumps(j))
    m["files"]["shards/000000/arrays.zarr/colors/zarr.json"]["bytes"] = meta.stat().st_size
    (dataset / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError,
                       match=r"colors/zarr.json: declares shape and type \(\[3, 6, 7\], 'int8'\)"):
        ldd_data.open(dataset).steps(0, 3, fields=["colors"])
