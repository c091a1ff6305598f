"""Compiled statistics kernels give exactly what their plain-Python / numpy counterparts give."""
import numpy as np
import pytest

from ldd_data.format import statistics as st


def _frames(rng, shape, change):
    """Frames that each change a few cells of the frame before (screens), or all of them."""
    a = rng.integers(0, 256, shape, dtype=np.uint8)
    for t in range(1, shape[0]):
        keep = rng.random(shape[1:]) >= change
        a[t][keep] = a[t - 1][keep]
    return a


@pytest.mark.parametrize("shape,change", [((400, 24, 80), 0.01), ((300, 24, 80), 0.6), ((200, 64), 0.1),
                                          ((50, 8, 8), 1.0), ((1, 24, 80), 0.0), ((300, 7, 9), 0.1),
                                          ((100, 3), 0.5)])
def test_byte_counts_by_runs_match_bincount(shape, change):
    a = _frames(np.random.default_rng(0), shape, change)
    a[: shape[0] // 3] = a[0]  # a long run of one frame
    want = np.bincount(a.reshape(-1), minlength=256)
    np.testing.assert_array_equal(st._byte_counts(a), want)
    np.testing.assert_array_equal(st._byte_counts_numpy(a.reshape(-1)), want)
    if a.ndim > 1 and a[0].size % 8 == 0:
        f = a.reshape(len(a), -1)
        kernel = getattr(st._frame_counts_kernel, "py_func", st._frame_counts_kernel)
        np.testing.assert_array_equal(kernel(f, f.view(np.uint64)), want)  # the uncompiled body


def test_histogram_of_signed_and_bool_grids_by_runs():
    rng = np.random.default_rng(1)
    a = _frames(rng, (200, 24, 80), 0.02)
    for v in (a.view(np.int8), a % 2 == 0):
        vals, counts = np.unique(v, return_counts=True)
        assert st._histogram(v) == {int(x): int(c) for x, c in zip(vals, counts)}
    assert st._histogram(a[:, ::2]) == st._histogram(np.ascontiguousarray(a[:, ::2]))  # a strided view


def _text_stats_by_groups(values):
    """The reference: strings grouped by how often they occur, each group tokenised whole."""
    from collections import Counter
    import pyarrow as pa
    import pyarrow.compute as pc
    arr = pa.array(values, pa.string())
    d = {"count": len(arr), "nulls": arr.null_count, "nonempty": 0, "tokens": 0, "token_counts": {}}
    vc = pc.value_counts(arr.drop_null())
    by_count = {}
    for v, n in zip(vc.field("values").to_pylist(), vc.field("counts").to_pylist()):
        if v:
            d["nonempty"] += n
            by_count.setdefault(n, []).append(v)
    for n, strings in by_count.items():
        for tok, k in Counter(st.tokenize("\n".join(strings))).items():
            d["token_counts"][tok] = d["token_counts"].get(tok, 0) + k * n
            d["tokens"] += k * n
    return d


def test_text_stats_by_chunks_equal_tokenising_whole_strings():
    import json
    import pyarrow as pa
    rng = np.random.default_rng(4)
    pieces = ["HP:12(12)", "T:", "Dlvl:1", "the", "The", "ÉTÉ", "ΟΔΟΣ", "naïve", "a_b", "x-y", "", " ", "  ",
              "\t", "\n", "ΣΑΣ", "İx", "K", "3", "--More--", "é\xa0é"]
    values = ["".join(rng.choice(pieces, int(rng.integers(0, 8))))
              + str(rng.integers(0, 50)) * int(rng.integers(0, 2))
              for _ in range(3000)]
    values += [None] * 20 + [""] * 30
    values = [values[i] for i in rng.permutation(len(values))]
    d = {"type": "text", **st._new_text()}
    st._update_text(d, pa.array(values, pa.string()))
    want = _text_stats_by_groups(values)
    assert json.dumps({k: d[k] for k in want}) == json.dumps(want)  # values and token order
