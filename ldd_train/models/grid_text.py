"""Grid + text encoder after SIR (Zhong et al. 2020, RTFM): per-cell embeddings of a symbol grid,
fused with the text (manual, task, step-level text such as the inventory) by FiLM layers that run
in both directions: the text, attended with a query from the current grid summary, sets a
per-channel scale and shift of the grid convolution (text -> grid), and the grid summary picks
what to read in the text at the next layer (grid -> text).

Used for RTFM, Messenger and grid views of Touchdown (segmentation windows); the recurrent core is
optional (``recurrent=False`` gives a feed-forward encoder).
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .base import Core, Encoder, EncoderOutput, FieldInfo, TextEncoder, encode_distinct

ID_FIELDS = ("panoid",)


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

    def __init__(self, fields: dict[str, FieldInfo], grid: str | None = None, emb: int = 32,
                 channels: int = 32, layers: int = 3, text_emb: int = 32, text_hidden: int = 32,
                 hidden: int = 128, recurrent: bool = True):
        super().__init__()
        grids = [n for n, f in fields.items() if f.kind == "grid" and f.classes > 0]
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
        self.inputs = tuple([grid] + self.text_fields)
        self.cell_emb = nn.Embedding(self.classes * self.depth, emb)
        self.register_buffer("offsets", torch.arange(self.depth) * self.classes, persistent=False)
        self.inp = nn.Conv2d(emb + 2, channels, 1)
        self.text = nn.ModuleDict({n: TextEncoder(fields[n].vocab_size, text_emb, text_hidden)
                                   for n in self.text_fields})
        tdim = 2 * text_hidden
        self.layers = nn.ModuleList(FiLM2Layer(channels, tdim) for _ in range(layers))
        self.fuse = nn.Sequential(nn.Linear(channels + tdim, hidden), nn.ReLU())
        self.core = Core(hidden, hidden) if recurrent else None
        self.rep_dim, self.cell_dim, self.text_dim = hidden, channels, tdim

    @staticmethod
    def wants(available: dict[str, str]) -> list[str]:
        """The first grid, the step text fields (not ids such as Touchdown's ``panoid``) and the episode
        text (manual, task...)."""
        grids = [n for n, k in available.items() if k == "grid"]
        texts = [n for n, k in available.items() if k in ("text", "episode_text") and n not in ID_FIELDS]
        return grids[:1] + texts

    def forward(self, obs: dict, state=None, done=None) -> EncoderOutput:
        g = obs[self.grid].long()
        B, T = g.shape[:2]
        g = g.flatten(0, 1)
        if self.depth == 1 and g.dim() == 3:
            g = g.unsqueeze(-1)
        g = g.clamp(0, self.classes - 1)
        x = self.cell_emb(g + self.offsets).sum(-2).permute(0, 3, 1, 2)       # [N, E, H, W]
        N, _, H, W = x.shape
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
