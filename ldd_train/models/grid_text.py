"""Grid + text encoder after SIR (Zhong et al. 2020, RTFM): per-cell embeddings of a symbol grid,
fused with the text (manual, task, step-level text such as the inventory) by FiLM layers that run
in both directions: the text, attended with a query from the current grid summary, sets a
per-channel scale and shift of the grid convolution (text -> grid), and the grid summary picks
what to read in the text at the next layer (grid -> text).

Words on the grid: when the inputs have a ``cell_words`` grid (``[H, W, L]`` word ids per cell, e.g.
RTFM's with ``words=True``), each cell also gets the sum of its words' embeddings, taken from the
manual's embedding table (``share_words``, as SIR reads cells and manual with one table); a grid word
the manual's vocabulary lacks (``you``, item kinds) gets a row of its own. Sharing needs the words of
both sides: :func:`add_word_tokens` puts them into the fields' :class:`FieldInfo` (pretraining and RL
call it); without them the cell words get a table of their own.

Sizes (``size``): ``small`` (the CPU default) and ``paper`` (the paper's SIR for RTFM: word embeddings
100, text RNN 200 per direction, representation 400, 5 FiLM2 layers of 64 channels). Explicit settings
override the preset's. Used for RTFM, Messenger and grid views of Touchdown (segmentation windows);
the recurrent core is optional (``recurrent=False`` gives a feed-forward encoder).
"""
from __future__ import annotations

import dataclasses
import logging

import torch
from torch import nn
from torch.nn import functional as F

from .base import Core, Encoder, EncoderOutput, FieldInfo, TextEncoder, encode_distinct

log = logging.getLogger(__name__)

ID_FIELDS = ("panoid",)
WORD_GRID = "cell_words"
#: how an environment's word-grid field description ends: this mark, then its words in id order
#: (``ldd_envs.rtfm.env.WORDS_MARK``; ldd_envs cannot import us, so the mark is written in both)
WORDS_MARK = "; words: "
SIZES = {
    "small": {"emb": 32, "channels": 32, "layers": 3, "text_emb": 32, "text_hidden": 32, "hidden": 128},
    "paper": {"emb": 100, "channels": 64, "layers": 5, "text_emb": 100, "text_hidden": 200, "hidden": 400},
}


def declared_words(description: str) -> tuple[str, ...]:
    """The words (id order) a word-grid field's description declares; () when it declares none."""
    head, mark, words = description.rpartition(WORDS_MARK)
    return tuple(words.split()) if mark else ()


def add_word_tokens(infos: dict[str, FieldInfo], vocabs: dict, specs: dict) -> dict[str, FieldInfo]:
    """``infos`` with the tokens a shared word table needs: the declared words of the ``cell_words``
    field (from its dataset/environment field spec in ``specs``) and the tokens of every text field's
    vocabulary (``vocabs``: name -> ``Vocab``). Unchanged when there is no word grid."""
    if WORD_GRID not in infos or WORD_GRID not in specs:
        return infos
    out = dict(infos)
    words = declared_words(specs[WORD_GRID].description)
    if words:
        out[WORD_GRID] = dataclasses.replace(infos[WORD_GRID], tokens=words, classes=len(words))
    for n, f in infos.items():
        if f.kind in ("text", "episode_text") and n in vocabs:
            out[n] = dataclasses.replace(f, tokens=tuple(vocabs[n].itos))
    return out


class FiLM2Layer(nn.Module):
    def __init__(self, channels: int, text_dim: int):
        super().__init__()
        self.query = nn.Linear(channels, text_dim)
        self.film = nn.Linear(text_dim, 2 * channels)
        self.conv = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor, text: torch.Tensor, mask: torch.Tensor):
        """x [N, C, H, W]; text [N, L, D] token features; mask [N, L]."""
        q = self.query(x.amax(dim=(2, 3)))                                   # grid -> text
        scores = (text * q.unsqueeze(1)).sum(-1).masked_fill(~mask, -1e9)
        att = torch.softmax(scores, -1) * mask.any(-1, keepdim=True)         # no text: attend nothing
        read = (att.unsqueeze(-1) * text).sum(1)                             # [N, D]
        gamma, beta = self.film(read).chunk(2, -1)                           # text -> grid
        y = self.conv(x) * (1 + gamma[..., None, None]) + beta[..., None, None]
        return x + F.relu(y), read


class GridTextEncoder(Encoder):
    name = "grid_text"

    def __init__(self, fields: dict[str, FieldInfo], grid: str | None = None, size: str = "small",
                 emb: int | None = None, channels: int | None = None, layers: int | None = None,
                 text_emb: int | None = None, text_hidden: int | None = None, hidden: int | None = None,
                 recurrent: bool = True, words: bool = True, share_words: bool = True,
                 share_with: str = "manual"):
        super().__init__()
        if size not in SIZES:
            raise ValueError(f"size must be one of {sorted(SIZES)}, not {size!r}")
        given = {"emb": emb, "channels": channels, "layers": layers, "text_emb": text_emb,
                 "text_hidden": text_hidden, "hidden": hidden}
        d = {k: (SIZES[size][k] if v is None else int(v)) for k, v in given.items()}
        grids = [n for n, f in fields.items() if f.kind == "grid" and f.classes > 0 and n != WORD_GRID]
        if grid is None:
            if not grids:
                raise ValueError("the grid_text encoder needs a grid field of symbol ids; "
                                 f"fields: {list(fields)}")
            grid = grids[0]
        self.grid = grid
        info = fields[grid]
        self.shape = info.shape                      # (H, W) or (H, W, C)
        self.depth = info.shape[2] if len(info.shape) == 3 else 1
        self.classes = info.classes
        self.text_fields = [n for n, f in fields.items()
                            if f.kind in ("text", "episode_text") and f.vocab_size]
        self.words = WORD_GRID if words and WORD_GRID in fields and WORD_GRID != grid else None
        self.inputs = tuple([grid] + ([self.words] if self.words else []) + self.text_fields)
        channels, tdim = d["channels"], 2 * d["text_hidden"]
        # modules in the order they always had (seeded initialisations stay the same without words)
        self.cell_emb = nn.Embedding(self.classes * self.depth, d["emb"])
        self.register_buffer("offsets", torch.arange(self.depth) * self.classes, persistent=False)
        self.inp = nn.Conv2d(d["emb"] + (d["text_emb"] if self.words else 0) + 2, channels, 1)
        self.text = nn.ModuleDict({n: TextEncoder(fields[n].vocab_size, d["text_emb"], d["text_hidden"])
                                   for n in self.text_fields})
        if self.words:
            self._word_table(fields, share_words, share_with, d["text_emb"])
        self.layers = nn.ModuleList(FiLM2Layer(channels, tdim) for _ in range(d["layers"]))
        self.fuse = nn.Sequential(nn.Linear(channels + tdim, d["hidden"]), nn.ReLU())
        self.core = Core(d["hidden"], d["hidden"]) if recurrent else None
        self.rep_dim, self.cell_dim, self.text_dim = d["hidden"], channels, tdim

    def _word_table(self, fields: dict[str, FieldInfo], share: bool, share_with: str, dim: int) -> None:
        """Set up the cell words' embedding (``dim`` wide): rows of ``share_with``'s table (else the first
        text field's) for the words its vocabulary has, rows of their own for the others."""
        info = fields[self.words]
        words = info.tokens
        host = share_with if share_with in self.text else next(iter(self.text), None)
        self.word_host = None
        if share and host is not None and words and fields[host].tokens:
            stoi = {t: i for i, t in enumerate(fields[host].tokens)}
            own = [w for w in words[1:] if w not in stoi]
            extra = {w: fields[host].vocab_size + j for j, w in enumerate(own)}
            index = [0] + [stoi[w] if w in stoi else extra[w] for w in words[1:]]
            self.word_host = host
            self.word_own = nn.Embedding(max(len(own), 1), dim)
            self.register_buffer("word_index", torch.tensor(index), persistent=False)
            return
        if share:
            log.warning("grid_text: the cell words are not shared with the text (%s); they get their own "
                        "table", "no text field" if host is None else "the fields carry no word lists "
                        "(ldd_train.models.grid_text.add_word_tokens)")
        self.word_own = nn.Embedding(max(len(words), info.classes, 2), dim, padding_idx=0)

    def _cell_words(self, ids: torch.Tensor) -> torch.Tensor:
        """``[N, H, W, L]`` word ids -> ``[N, D, H, W]``: the sum of each cell's word embeddings."""
        ids = ids.long()
        if self.word_host is None:
            e = self.word_own(ids.clamp(0, self.word_own.num_embeddings - 1))
        else:
            table = torch.cat([self.text[self.word_host].emb.weight, self.word_own.weight])
            idx = self.word_index[ids.clamp(0, len(self.word_index) - 1)]
            e = F.embedding(idx, table, padding_idx=0)
        return (e * (ids > 0).unsqueeze(-1)).sum(-2).permute(0, 3, 1, 2)

    @staticmethod
    def wants(available: dict[str, str]) -> list[str]:
        """The first grid of symbols, the ``cell_words`` grid when there is one, the step text fields (not
        ids such as Touchdown's ``panoid``) and the episode text (manual, task...)."""
        grids = [n for n, k in available.items() if k == "grid" and n != WORD_GRID]
        words = [WORD_GRID] if available.get(WORD_GRID) == "grid" else []
        texts = [n for n, k in available.items() if k in ("text", "episode_text") and n not in ID_FIELDS]
        return grids[:1] + words + texts

    def forward(self, obs: dict, state=None, done=None) -> EncoderOutput:
        g = obs[self.grid].long()
        B, T = g.shape[:2]
        g = g.flatten(0, 1)
        if self.depth == 1 and g.dim() == 3:
            g = g.unsqueeze(-1)
        g = g.clamp(0, self.classes - 1)
        x = self.cell_emb(g + self.offsets).sum(-2).permute(0, 3, 1, 2)       # [N, E, H, W]
        N, _, H, W = x.shape
        if self.words:
            x = torch.cat([x, self._cell_words(obs[self.words].flatten(0, 1))], 1)
        coords = torch.stack(torch.meshgrid(torch.linspace(-1, 1, H, device=x.device),
                                            torch.linspace(-1, 1, W, device=x.device), indexing="ij"))
        x = F.relu(self.inp(torch.cat([x, coords.expand(N, -1, -1, -1)], 1)))
        if self.text_fields:
            feats, masks = [], []
            for n, enc in self.text.items():
                f, _, m = encode_distinct(enc, obs[n].flatten(0, 1))
                feats.append(f)
                masks.append(m)
            text, mask = torch.cat(feats, 1), torch.cat(masks, 1)
        else:
            text = x.new_zeros(N, 1, self.text_dim)
            mask = torch.zeros(N, 1, dtype=torch.bool, device=x.device)
        read = x.new_zeros(N, self.text_dim)
        for layer in self.layers:
            x, read = layer(x, text, mask)
        h = self.fuse(torch.cat([x.amax(dim=(2, 3)), read], -1)).view(B, T, -1)
        h, state = self.recur(h, state, done)
        return EncoderOutput(h, state, x.view(B, T, *x.shape[1:]))
