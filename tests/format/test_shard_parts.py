"""A shard written from the writer's batches as they are (no joined copy, helper threads) is the
shard written from one joined array in one thread, byte for byte."""
import hashlib
import json

import numpy as np
import pytest

from ldd_data.format import statistics as st, zarr_write
from ldd_data.format.schema import FieldSpec
from ldd_data.format.writer import TrajectoryWriter


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("codec", ["blosc", "zstd", "lz4"])
@pytest.mark.parametrize("sizes,chunk", [([5, 7, 1, 20], 6), ([3], 4), ([4, 4], 4), ([1, 1, 1], 8), ([9], 2)])
def test_array_from_parts_equals_array_from_their_concatenation(tmp_path, codec, sizes, chunk):
    rng = np.random.default_rng(sum(sizes))
    parts = [rng.integers(-3, 3, (n, 3, 5)).astype(np.int16) for n in sizes]
    whole = zarr_write.write_array(tmp_path / "whole", np.concatenate(parts), chunk, codec=codec)
    split = zarr_write.write_array(tmp_path / "parts", parts, chunk, codec=codec)
    a, b = _files(tmp_path / "whole"), _files(tmp_path / "parts")
    assert a == b and whole == split
    for rel, data in a.items():  # the checksums are those of the files on disk
        assert split[rel] == {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def test_dense_statistics_of_parts_equal_those_of_the_whole():
    rng = np.random.default_rng(0)
    for spec, make in ((FieldSpec("g", "int8", (4, 16), "grid"), lambda n: rng.integers(-5, 9, (n, 4, 16))),
                       (FieldSpec("c", "uint8", (2,), "scalar"), lambda n: rng.integers(0, 200, (n, 2))),
                       (FieldSpec("b", "uint8", (3,), "grid"), lambda n: rng.integers(250, 256, (n, 3)))):
        parts = [make(n).astype(spec.np_dtype) for n in (30, 1, 12)]
        parts[1][:] = 7  # a value only one part has: the histogram's key order is still the whole's
        a, b = st.new_field_stats(spec), st.new_field_stats(spec)
        st.update_field_stats(a, spec, np.concatenate(parts))
        st.update_dense_stats(b, spec, parts)
        assert json.dumps(a) == json.dumps(b)


def test_writer_output_is_the_same_with_and_without_helper_threads(tmp_path):
    fields = [FieldSpec("chars", "uint8", (6, 10), "grid"), FieldSpec("colors", "int8", (6, 10), "grid"),
              FieldSpec("cursor", "uint8", (2,), "scalar"), FieldSpec("message", "string", (), "text")]
    rng = np.random.default_rng(4)

    def write(root, threads):
        with TrajectoryWriter(root, fields=fields, name="same", shard_bytes=4000, threads=threads) as w:
            for _ in range(5):
                n = int(rng.integers(20, 90))
                steps = {"chars": rng.integers(32, 40, (n, 6, 10), dtype=np.uint8),
                         "colors": rng.integers(-2, 8, (n, 6, 10), dtype=np.int8),
                         "cursor": rng.integers(0, 6, (n, 2), dtype=np.uint8),
                         "message": [f"hit {i % 7} orc" for i in range(n)], "action": rng.integers(0, 9, n)}
                h = w.begin_episode("test")
                for i in range(0, n, 15):  # shards of several batches, chunks across them
                    h.append({k: v[i:i + 15] for k, v in steps.items()})
                h.finish()
        return _files(root)

    rng = np.random.default_rng(4)
    threaded = write(tmp_path / "a", True)
    rng = np.random.default_rng(4)
    inline = write(tmp_path / "b", False)
    assert sum(k.endswith("stats.json") for k in threaded) > 3  # several shards of several batches
    a, b = (json.loads(m.pop("manifest.json")) for m in (threaded, inline))
    assert {**a, "created_at": 0, "updated_at": 0} == {**b, "created_at": 0, "updated_at": 0}
    assert threaded == inline
