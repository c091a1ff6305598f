"""Our datasets are standard Zarr v3: a dataset written at the defaults, with every field kind and
every numeric dtype a dense array can have, is read array by array by TensorStore (Google's C++
implementation, zarr3 driver) and by zarr-python without a warning, equal to what ldd_data reads.
The legacy numcodecs.lz4 arrays of format 1.1 fail both checks, which shows the checks can fail."""
import warnings
from pathlib import Path

import numpy as np
import pytest

import ldd_data
from ldd_data import FieldSpec, TrajectoryWriter
from tests.conftest import ALL_FIELDS, make_episode

V1_1 = Path(__file__).parent / "data" / "v1.1-lz4"
# dense arrays of the dtypes ALL_FIELDS lacks (it has uint8, int16 grids and scalars)
EXTRA = [FieldSpec("mask", "bool", (5,), "grid"), FieldSpec("depth", "float32", (4, 3), "grid"),
         FieldSpec("pos", "float64", (2,), "scalar"), FieldSpec("ids", "int64", (3,), "scalar"),
         FieldSpec("colours", "int8", (6, 5), "grid"), FieldSpec("wide", "uint16", (7,), "grid")]


def _episode(rng, n):
    e = make_episode(rng, n)
    for f in EXTRA:
        v = rng.integers(-50, 50, (n, *f.shape))
        e.steps[f.name] = (v > 0) if f.dtype == "bool" else (v * 0.37 if f.dtype.startswith("float") else
                                                             np.abs(v) if f.dtype == "uint16" else v)
        e.steps[f.name] = np.asarray(e.steps[f.name]).astype(f.dtype)
    e.steps["tty_chars"][:, 5:] = 32  # mostly blank, like a screen: LZ4 blocks, not stored bytes
    return e


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    rng = np.random.default_rng(3)
    out = tmp_path_factory.mktemp("interop") / "ds"
    with TrajectoryWriter(out, fields=ALL_FIELDS + EXTRA, shard_bytes=200_000) as w:  # the defaults
        for n in (150, 7, 90, 1, 60):
            w.add_episode(_episode(rng, n))
    ds = ldd_data.open(out)
    assert len(ds.shards) >= 3
    return ds


def _arrays(ds):
    """(shard index, field, array folder, what ldd_data reads) for every dense array of every shard."""
    dense = [f.name for f in ds.fields if f.dense]
    assert len(dense) == 9
    for k, sh in enumerate(ds.shards):
        for name in dense:
            a = ds.array(k, name)
            assert a.codec == "blosc"
            yield k, name, a.path, a[0:sh["steps"]]


def test_tensorstore_reads_every_dense_array(dataset):
    ts = pytest.importorskip("tensorstore", reason="TensorStore is not installed (pip install -e '.[dev]')")
    n = 0
    for k, name, path, ours in _arrays(dataset):
        got = ts.open({"driver": "zarr3", "kvstore": {"driver": "file", "path": str(path)}},
                      read=True).result().read().result()
        assert got.dtype == ours.dtype and got.shape == ours.shape, (k, name)
        np.testing.assert_array_equal(got, ours, err_msg=f"shard {k} {name}")
        n += 1
    assert n == 9 * len(dataset.shards)


def test_zarr_python_reads_every_dense_array_without_a_warning(dataset):
    import zarr
    for k, name, path, ours in _arrays(dataset):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            z = zarr.open_array(store=zarr.storage.LocalStore(path.parent, read_only=True), path=path.name,
                                zarr_format=3, mode="r")
            got = z[:]
        assert not caught, [str(w.message) for w in caught]
        np.testing.assert_array_equal(got, ours, err_msg=f"shard {k} {name}")


def test_legacy_lz4_arrays_fail_both_checks():
    """Format 1.1's default (numcodecs.lz4): ldd_data still reads it, TensorStore refuses it and
    zarr-python warns that it is not a Zarr v3 codec."""
    import zarr
    path = V1_1 / "shards/000000/arrays.zarr/tty_chars"
    ours = ldd_data.open(V1_1).array(0, "tty_chars")
    assert ours.codec == "lz4"
    with pytest.warns(UserWarning, match="not in the Zarr version 3 specification"):
        z = zarr.open_array(store=zarr.storage.LocalStore(path.parent, read_only=True), path=path.name,
                            zarr_format=3, mode="r")
        np.testing.assert_array_equal(z[:], ours[0:ours.shape[0]])
    ts = pytest.importorskip("tensorstore", reason="TensorStore is not installed (pip install -e '.[dev]')")
    with pytest.raises(ValueError, match="codecs"):
        ts.open({"driver": "zarr3", "kvstore": {"driver": "file", "path": str(path)}}, read=True).result()
