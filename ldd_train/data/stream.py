"""``[B, T]`` windows from an ldd dataset: lanes of consecutive episodes or random windows.

``WindowStream(path_or_dataset, batch_size=B, seq_len=T, mode="lanes" | "random", ...)`` is a
``torch.utils.data.IterableDataset`` yielding dicts of tensors:

* every selected field: dense ``[B, T, *shape]`` (stored dtype), scalars ``[B, T]``, text
  ``[B, T, L]`` int64 token ids (0 = padding, 1 = unknown);
* ``done`` bool ``[B, T]`` (true on the last step of an episode), ``episode_id`` and ``t`` int64
  ``[B, T]`` (-1 on padding), ``mask`` bool ``[B, T]`` (false on padding);
* episode-level text named in ``episode_text`` (``manual``, ``task``...) as ``[B, T, L]`` ids of the
  episode each step belongs to.

Vocabularies are the dataset's own (``load_vocab``, cached per setting): ``vocab_min_count`` and
``vocab_max_size`` choose them, ``vocabs`` gives them outright.

Reading: where the dataset has ``direct_reads`` (a local one) each lane segment is copied straight
from the reader's decoded-chunk cache into the batch (``Dataset.read_into``; the stream limits that
cache to the few chunks per array its rows need, ``set_chunk_cache``, also on a dataset object passed
in), and ``episode_id``, ``t`` and ``done`` come from the episodes table (what a valid dataset
stores); other datasets are read ``readahead`` steps per lane at a time. With ``decode_threads=N > 0``
(default 0) on a dataset that ``decodes_ahead``, the next batch is planned one batch ahead and its
chunks are decoded on N threads of the reader (``Dataset.decode_ahead``) while this batch is copied;
batches, cursors and errors are exactly those of N = 0. It pays for zstd-compressed datasets
(+1..20% on 2 cores); with lz4 (the default codec since format 1.1) decoding is cheap and the
hand-off costs more than it saves, so it is off. Step text comes as per-distinct-string ids
(``Dataset.text_codes``), each distinct string is tokenised once per stream (``Vocab.encode_table``),
and a batch's text is one gather from that token table.

Lanes (as NLE's ``TtyrecDataset``): each of the B lanes reads episodes back to back and takes the
next episode of its shard's (seeded, per-epoch shuffled) queue when one ends. Random: each row is a
window starting uniformly over the valid starts of the shard's episodes (``0 .. length-T``; an
episode shorter than T gives one window at 0, padded).

Episodes: those of ``split`` (all when None), narrowed to the ids in ``episodes`` when given.

Sharding: the episodes (of ``split``) are dealt to ``world_size * num_workers`` shards, rank-major,
by a seeded permutation fixed across epochs, so shards are disjoint and together cover every
episode. ``state_dict()`` is the cursor after the last batch handed out (a :class:`StreamCursor` as
plain data); a stream given it with ``load_state_dict`` continues with exactly the batches an
uninterrupted run would give (in-process iteration, with or without the prefetch thread; DataLoader
workers each keep their own cursor and are not resumable from the main process).
"""
from __future__ import annotations

import hashlib
import queue
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

import ldd_data
from ldd_data.format.schema import EPISODE_LANGUAGE

from .vocab import Vocab, load_vocab, manifest_fingerprint

STATE_VERSION = 1
DECODE_THREADS = 0  # default decode_threads (module docstring: worth 1 for zstd datasets, not for lz4)
RESERVED = ("reward", "timestamp")


def shard_index(rank: int = 0, world_size: int = 1, worker: int = 0, num_workers: int = 1) -> tuple[int, int]:
    """(shard, num_shards) of a DDP rank and DataLoader worker."""
    return rank * num_workers + worker, world_size * num_workers


@dataclass
class StreamCursor:
    """Where a stream is after the batches it handed out: ``batches`` made, the position ``pos`` in
    epoch ``epoch`` of its shard's episode order (lanes mode), and per lane ``[row, t]``: the episode
    row it reads and the next step (row -1: none yet). ``config`` says which stream it belongs to
    (settings, shard, dataset fingerprint). ``to_dict`` / ``from_dict``: the plain form
    ``WindowStream.state_dict`` hands out and checkpoints store."""
    config: dict[str, Any]
    batches: int = 0
    epoch: int = 0
    pos: int = 0
    lanes: list[list[int]] = field(default_factory=list)

    def copy(self) -> StreamCursor:
        """A copy (what deepcopy gives, for this known shape, at a fraction of the cost)."""
        return StreamCursor(dict(self.config), self.batches, self.epoch, self.pos,
                            [list(x) for x in self.lanes])

    def to_dict(self) -> dict[str, Any]:
        return {"version": STATE_VERSION, "config": dict(self.config), "batches": self.batches,
                "epoch": self.epoch, "pos": self.pos, "lanes": [list(x) for x in self.lanes]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StreamCursor:
        if d.get("version") != STATE_VERSION:
            raise ValueError(f"unknown stream state version {d.get('version')}")
        return cls(dict(d["config"]), int(d["batches"]), int(d["epoch"]), int(d["pos"]),
                   [[int(r), int(t)] for r, t in d["lanes"]])


def _torch(a: np.ndarray) -> torch.Tensor:
    if a.dtype == np.uint16 or a.dtype == np.uint32:
        a = a.astype(np.int64)
    return torch.from_numpy(a)


class WindowStream(torch.utils.data.IterableDataset):
    def __init__(self, source: Any, batch_size: int, seq_len: int, mode: str = "lanes",
                 fields: Iterable[str] | None = None, drop: Iterable[str] = (),
                 text_len: int = 32, episode_text: Sequence[str] = (), episode_text_len: int = 256,
                 split: str | None = None, seed: int = 0, shuffle: bool = True,
                 epochs: int | None = None, num_batches: int | None = None,
                 rank: int = 0, world_size: int = 1, prefetch: int = 2, readahead: int = 512,
                 vocab_cache_dir: str | None = None, vocabs: dict[str, Vocab] | None = None,
                 vocab_min_count: int = 1, vocab_max_size: int | None = None,
                 decode_threads: int | None = None, episodes: Sequence[int] | None = None):
        if mode not in ("lanes", "random"):
            raise ValueError(f"mode must be 'lanes' or 'random', not {mode!r}")
        self.ds = source if isinstance(source, ldd_data.Dataset) else ldd_data.open(source)
        self.B, self.T, self.mode = int(batch_size), int(seq_len), mode
        spec = {f.name: f for f in self.ds.fields}
        drop = set(drop)
        names = [n for n in (list(spec) if fields is None else list(fields)) if n not in drop]
        unknown = [n for n in names if n not in spec and n not in RESERVED] + \
                  [n for n in drop if n not in spec and n not in RESERVED and n not in EPISODE_LANGUAGE]
        if unknown:
            raise KeyError(f"{self.ds.name}: no fields {unknown}; it has {list(spec)}")
        self.fields = names
        self.specs = spec
        self.text_fields = [n for n in names if n in spec and spec[n].kind == "text"]
        self.episode_text = [n for n in episode_text if n not in drop]
        self.text_len, self.episode_text_len = int(text_len), int(episode_text_len)
        self.split, self.seed, self.shuffle = split, int(seed), bool(shuffle)
        self.epochs, self.num_batches = epochs, num_batches
        self.rank, self.world_size = int(rank), int(world_size)
        self.prefetch, self.readahead = int(prefetch), int(readahead)
        self.decode_threads = DECODE_THREADS if decode_threads is None else int(decode_threads)
        self.vocabs = dict(vocabs or {})
        for n in self.text_fields + self.episode_text:
            if n not in self.vocabs:
                self.vocabs[n] = load_vocab(self.ds, n, min_count=vocab_min_count, max_size=vocab_max_size,
                                            cache_dir=vocab_cache_dir)
        ep = self.ds.episodes
        rows = np.arange(ep.num_rows)
        if split is not None:
            rows = rows[np.asarray([s == split for s in ep["split"].to_pylist()], bool)]
        self._ids = ep["episode_id"].to_numpy()
        self._episodes = None
        if episodes is not None:  # e.g. the training or held-out part of a split
            wanted = np.unique(np.asarray(list(episodes), np.int64))
            missing = np.setdiff1d(wanted, self._ids)
            if len(missing):
                raise KeyError(f"{self.ds.name}: no episodes {missing[:10].tolist()}")
            rows = rows[np.isin(self._ids[rows], wanted)]
            self._episodes = hashlib.sha256(wanted.tobytes()).hexdigest()
        self._rows = rows
        self._offs = ep["offset"].to_numpy()
        self._lens = ep["length"].to_numpy()
        self._ep_text = {n: ep[n].to_pylist() for n in self.episode_text}
        self._state: StreamCursor | None = None
        self._fingerprint = manifest_fingerprint(self.ds)

    @property
    def num_episodes(self) -> int:
        """Episodes of the selection (``split``, ``episodes``) over all shards."""
        return len(self._rows)

    # -- sharding and order
    def shard(self) -> tuple[int, int]:
        info = torch.utils.data.get_worker_info()
        w, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        return shard_index(self.rank, self.world_size, w, nw)

    def shard_rows(self, shard: int, num_shards: int) -> np.ndarray:
        """Episode rows (of the episodes table) of one shard, in their fixed order."""
        perm = np.random.default_rng([self.seed, 0]).permutation(self._rows) if self.shuffle else self._rows
        return np.sort(perm[shard::num_shards])

    def shard_episode_ids(self, shard: int, num_shards: int) -> list[int]:
        return [int(self._ids[r]) for r in self.shard_rows(shard, num_shards)]

    def _order(self, rows: np.ndarray, shard: int, epoch: int) -> np.ndarray:
        if not self.shuffle:
            return rows
        return np.random.default_rng([self.seed, 2, shard, epoch]).permutation(rows)

    # -- cursor
    def _config(self, shard: int, num_shards: int) -> dict:
        return {"mode": self.mode, "B": self.B, "T": self.T, "seed": self.seed, "shuffle": self.shuffle,
                "split": self.split, "episodes": self._episodes, "shard": shard, "num_shards": num_shards,
                "dataset": self._fingerprint}

    def _fresh_state(self, shard: int, num_shards: int) -> StreamCursor:
        return StreamCursor(self._config(shard, num_shards), lanes=[[-1, 0] for _ in range(self.B)])

    def state_dict(self) -> dict:
        """The cursor after the last batch handed out, as plain data (``StreamCursor.to_dict``)."""
        s = self._state if self._state is not None else self._fresh_state(*self.shard())
        return s.to_dict()

    def load_state_dict(self, state: dict) -> None:
        cursor = StreamCursor.from_dict(state)
        want = self._config(cursor.config["shard"], cursor.config["num_shards"])
        if cursor.config != want:
            diff = {k: (cursor.config.get(k), v) for k, v in want.items() if cursor.config.get(k) != v}
            raise ValueError(f"stream state does not match this stream: {diff}")
        self._state = cursor

    # -- producing
    def _plan_lanes(self, st: StreamCursor, rows: np.ndarray, shard: int, orders: dict) -> list:
        segs = []  # (b, dst, row, t, n)
        for b in range(self.B):
            lane = st.lanes[b]
            filled = 0
            while filled < self.T:
                if lane[0] < 0:
                    r = self._next_episode(st, rows, shard, orders)
                    if r < 0:
                        break
                    lane[0], lane[1] = r, 0
                r, t = lane
                n = min(self.T - filled, int(self._lens[r]) - t)
                segs.append((b, filled, r, t, n))
                filled += n
                lane[1] = t + n
                if lane[1] >= self._lens[r]:
                    lane[0], lane[1] = -1, 0
        return segs

    def _next_episode(self, st: StreamCursor, rows: np.ndarray, shard: int, orders: dict) -> int:
        if len(rows) == 0:
            return -1
        while self.epochs is None or st.epoch < self.epochs:
            e = st.epoch
            if e not in orders:
                orders.clear()
                orders[e] = self._order(rows, shard, e)
            if st.pos < len(rows):
                st.pos += 1
                return int(orders[e][st.pos - 1])
            st.epoch, st.pos = e + 1, 0
        return -1

    def _plan_random(self, st: StreamCursor, rows: np.ndarray, shard: int, cum: np.ndarray) -> list:
        if len(rows) == 0:
            return []
        rng = np.random.default_rng([self.seed, 1, shard, st.batches])
        u = rng.integers(0, int(cum[-1]), self.B)
        k = np.searchsorted(cum, u, side="right")
        segs = []
        for b in range(self.B):
            r = int(rows[k[b]])
            start = int(u[b] - (cum[k[b]] - max(1, self._lens[r] - self.T + 1)))
            segs.append((b, 0, r, start, min(self.T, int(self._lens[r]) - start)))
        return segs

    def _alloc(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """A batch's arrays (padding values in place), and the text-id arrays (-1: none)."""
        B, T = self.B, self.T
        out = {"episode_id": np.full((B, T), -1, np.int64), "t": np.full((B, T), -1, np.int64),
               "done": np.zeros((B, T), bool), "mask": np.zeros((B, T), bool)}
        codes = {}
        for n in self.fields:
            if n in RESERVED:
                out[n] = np.zeros((B, T), np.float32 if n == "reward" else np.float64)
            elif n in self.text_fields:
                codes[n] = np.full((B, T), -1, np.int32)
            else:
                f = self.specs[n]
                out[n] = np.zeros((B, T, *f.shape), f.np_dtype)
        for n in self.episode_text:
            out[n] = np.zeros((B, T, self.episode_text_len), np.int64)
        return out, codes

    def _token_table(self, name: str, tables: dict) -> np.ndarray:
        """Token ids of every distinct string of text field ``name`` read so far, row 0 (null) all
        padding: row ``i + 1`` encodes ``ds.text_values(name)[i]``; grown as new strings appear."""
        values = self.ds.text_values(name)
        tab = tables.get(name)
        if tab is None or len(tab) - 1 < len(values):
            v = self.vocabs[name]
            dt = np.uint16 if len(v) <= 1 << 16 else np.int32  # small: one row per distinct string
            have = 0 if tab is None else len(tab) - 1
            new = v.encode_table(values[have:], self.text_len, dt)
            head = np.zeros((1, self.text_len), dt) if tab is None else tab
            tab = tables[name] = np.concatenate([head, new])
        return tab

    def _produce(self, st: StreamCursor):
        shard, num_shards = st.config["shard"], st.config["num_shards"]
        rows = self.shard_rows(shard, num_shards)
        orders: dict = {}
        cum = np.cumsum(np.maximum(1, self._lens[rows] - self.T + 1)) if len(rows) else None
        read_fields = [n for n in self.fields if n not in self.text_fields]
        step_fields = ["episode_id", "t", "done"] + read_fields
        direct = self.ds.direct_reads
        bufs: dict[int, tuple[int, int, dict]] = {}
        ep_enc: dict[tuple[str, int], np.ndarray] = {}
        tables: dict[str, np.ndarray] = {}
        lanes = self.mode == "lanes"
        if direct:
            # a row reads at most two chunks per array and batch (lanes go on where they stopped)
            self.ds.set_chunk_cache(4 * self.B + 4)
        ahead = direct and self.decode_threads > 0 and self.ds.decodes_ahead
        if ahead:
            self.ds.set_decode_threads(self.decode_threads)
        steps = np.arange(max(self._lens.max(initial=0), 1), dtype=np.int64)

        def plan():
            """The next batch's segments and the cursor after it (None: no more batches), its
            chunks sent to the decode threads; planned one batch ahead, so they decode while
            this thread copies the batch before it."""
            if self.num_batches is not None and st.batches >= self.num_batches:
                return None
            segs = (self._plan_lanes(st, rows, shard, orders) if lanes
                    else self._plan_random(st, rows, shard, cum))
            if not segs:
                return None
            st.batches += 1
            if ahead:
                self.ds.decode_ahead([(int(self._offs[r]) + t, int(self._offs[r]) + t + n)
                                      for _, _, r, t, n in segs], read_fields)
            return segs, st.copy()

        nxt = plan()
        while nxt is not None:
            segs, state = nxt
            nxt = plan() if ahead else None
            out, codes = self._alloc()
            for b, dst, r, t, n in segs:
                g = int(self._offs[r]) + t
                sl = slice(dst, dst + n)
                if direct:  # straight from the reader's caches into the batch
                    views = {k: out[k][b, sl] for k in read_fields}
                    for k in self.text_fields:
                        views[k] = codes[k][b, sl]
                    if views:
                        self.ds.read_into(g, g + n, views)
                    # the step columns a valid dataset has (validate checks them): no Parquet read
                    out["episode_id"][b, sl] = self._ids[r]
                    out["t"][b, sl] = steps[t:t + n]
                    if t + n == self._lens[r]:
                        out["done"][b, dst + n - 1] = True
                else:  # a lane buffer of `readahead` steps, filled by one read
                    buf = bufs.get(b) if lanes else None
                    if buf is None or not (buf[0] <= g and g + n <= buf[1]):
                        end = int(self._offs[r] + self._lens[r])
                        hi = min(end, g + max(n, self.readahead)) if lanes else g + n
                        arrays = {k: np.empty((hi - g, *a.shape[2:]), a.dtype)
                                  for k, a in [*((k, out[k]) for k in step_fields), *codes.items()]}
                        self.ds.read_into(g, hi, arrays)
                        buf = bufs[b] = (g, hi, arrays)
                    lo = g - buf[0]
                    for k, a in buf[2].items():
                        (codes[k] if k in codes else out[k])[b, sl] = a[lo:lo + n]
                out["mask"][b, sl] = True
                for f in self.episode_text:
                    e = ep_enc.get((f, r))
                    if e is None:
                        e = ep_enc[(f, r)] = self.vocabs[f].encode(self._ep_text[f][r], self.episode_text_len)
                    out[f][b, sl] = e
            for f, c in codes.items():  # one gather per field; -1 (no text, padding) -> row 0
                c += 1
                out[f] = self._token_table(f, tables)[c].astype(np.int64)
            yield {k: _torch(v) for k, v in out.items()}, state
            if not ahead:
                nxt = plan()

    def __iter__(self):
        shard, num_shards = self.shard()
        st = self._state.copy() if self._state is not None else self._fresh_state(shard, num_shards)
        if (st.config["shard"], st.config["num_shards"]) != (shard, num_shards):
            raise ValueError(f"stream state is for shard {st.config['shard']}/{st.config['num_shards']},"
                             f" this iterator is shard {shard}/{num_shards}")
        gen = self._produce(st)
        if self.prefetch <= 0:
            for batch, s in gen:
                self._state = s
                yield batch
            return
        q: queue.Queue = queue.Queue(maxsize=self.prefetch)
        stop = threading.Event()
        END = object()

        def work():
            try:
                for item in gen:
                    while not stop.is_set():
                        try:
                            q.put(item, timeout=0.1)
                            break
                        except queue.Full:
                            continue
                    if stop.is_set():
                        return
                q.put(END)
            except BaseException as e:  # noqa: BLE001 (any error, KeyboardInterrupt too, goes to the consumer)
                q.put(e)

        th = threading.Thread(target=work, daemon=True, name="ldd-prefetch")
        th.start()
        try:
            while True:
                item = q.get()
                if item is END:
                    return
                if isinstance(item, BaseException):
                    raise item
                batch, s = item
                self._state = s
                yield batch
        finally:
            stop.set()
            th.join(timeout=5)
