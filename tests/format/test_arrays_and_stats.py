"""Our fast Zarr shard reader agrees with zarr-python; histograms agree with numpy."""
import numpy as np
import pytest

import ldd_data
from ldd_data import FieldSpec, TrajectoryWriter
from ldd_data.format.statistics import _histogram, tokenize


@pytest.mark.filterwarnings("ignore:Numcodecs codecs are not in the Zarr version 3")
@pytest.mark.parametrize("codec", ["lz4", "zstd"])
def test_fast_reader_equals_zarr_python(tmp_path, codec):
    rng = np.random.default_rng(3)
    fields = [FieldSpec("a", "uint8", (24, 80)), FieldSpec("b", "int16", (5, 5, 3)),
              FieldSpec("c", "float32", (2,), "scalar"), FieldSpec("z", "uint8", (7, 7))]
    with TrajectoryWriter(tmp_path / "ds", fields=fields, shard_bytes=500_000, codec=codec) as w:
        for n in (1, 67, 68, 69, 300, 5):
            w.add_episode(ldd_data.Episode(steps={
                "a": rng.integers(0, 256, (n, 24, 80), dtype=np.uint8),
                "b": rng.integers(-9999, 9999, (n, 5, 5, 3)).astype(np.int16),
                "c": rng.standard_normal((n, 2)).astype(np.float32),
                "z": np.zeros((n, 7, 7), np.uint8)}, source="t"))  # all fill value: still on disk
    ds = ldd_data.open(tmp_path / "ds")
    assert len(ds.shards) > 1
    for k, sh in enumerate(ds.shards):
        for f in fields:
            fast, ref = ds.array(k, f.name), ds.array(k, f.name, fast=False)
            assert type(fast).__name__ == "FastShardArray" and fast.codec == codec
            n = sh["steps"]
            np.testing.assert_array_equal(fast[0:n], ref[:])
            for _ in range(30):
                a = int(rng.integers(0, n))
                b = int(rng.integers(a, n + 1))
                np.testing.assert_array_equal(fast[a:b], ref[a:b])


@pytest.mark.parametrize("dtype", [np.uint8, np.int8, np.bool_, np.int16, np.uint16, np.int32, np.int64])
def test_histogram_matches_numpy_unique(dtype):
    a = np.random.default_rng(0).integers(-40000, 40000, 100_001).astype(dtype)
    vals, counts = np.unique(a, return_counts=True)
    assert _histogram(a) == {int(v): int(c) for v, c in zip(vals, counts)}


def test_tokenize():
    assert tokenize("You see here 2 Élven-mithril coats.--More--") == ["you", "see", "here", "2", "élven",
                                                                       "mithril", "coats", "more"]


def test_byte_count_kernel_matches_numpy():
    from ldd_data.format.statistics import _byte_counts, _byte_counts_numpy
    b = np.random.default_rng(1).integers(0, 256, 100_003).astype(np.uint8)
    np.testing.assert_array_equal(_byte_counts(b), np.bincount(b, minlength=256))
    np.testing.assert_array_equal(_byte_counts_numpy(b), np.bincount(b, minlength=256))


def test_ascii_fast_path_tokenises_like_the_regex():
    import re
    rng = np.random.default_rng(2)
    alphabet = list("abcXYZ019_ -:/()$\n\t.,!'\"") + ["é", "ß", "日"]
    for _ in range(300):
        s = "".join(rng.choice(alphabet, int(rng.integers(0, 40))))
        assert tokenize(s) == re.findall(r"\w+", s.lower()), s
