"""NetHack encoder after the ChaoticDwarf design (NetHack Challenge 2021): the message line, the
status lines and the screen are encoded separately, plus a crop of the screen around the cursor
(where the hero is), fused and fed to a recurrent core.

Language enters only through the ``message`` and ``status`` text fields: rows 0 and 22-23 of the
screen input are blanked, so dropping a text field (``--drop message``) really removes it from
what the model sees, as the paper's ``no-msg`` / ``no-msg,stats`` ablations need.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from ldd_data.sources.tty import COLS, ROWS, STATUS_ROW

from .base import Core, Encoder, EncoderOutput, FieldInfo, TextEncoder, encode_distinct

SPACE = 32
COLOR_CLASSES = 64   # NLE colours 0..15, +8 bright, +16 reverse; int8 values clamped into range


class NetHackEncoder(Encoder):
    name = "nethack"
    # the dynamics decoder it gets by default (models/dynamics.py): a per-cell keep/change gate, which
    # learns the map's changes (the hero's and the pet's old squares) that the copy bonus never left
    decoder = "gate"

    def __init__(self, fields: dict[str, FieldInfo], emb: int = 32, hidden: int = 256, crop: int = 9,
                 channels: int = 32, text_emb: int = 32, text_hidden: int = 64, recurrent: bool = True,
                 text_cells: bool = True, message_prior: str = "blank"):
        super().__init__()
        if "tty_chars" not in fields:
            raise ValueError("the nethack encoder needs a tty_chars field")
        self.use_colors = "tty_colors" in fields
        self.use_cursor = "tty_cursor" in fields
        self.text_fields = [n for n in ("message", "status") if n in fields]
        self.inputs = tuple(["tty_chars"] + (["tty_colors"] if self.use_colors else [])
                            + (["tty_cursor"] if self.use_cursor else []) + self.text_fields)
        self.crop = crop
        if message_prior not in ("blank", "copy"):
            raise ValueError(f"message_prior {message_prior!r}: blank | copy")
        self.message_prior = message_prior
        cemb = emb // 2 if self.use_colors else emb
        self.char_emb = nn.Embedding(256, emb - (emb // 2) if self.use_colors else emb)
        self.color_emb = nn.Embedding(COLOR_CLASSES, cemb) if self.use_colors else None
        self.cell_dim = channels
        self.screen_conv = nn.Conv2d(emb + 2, channels, 3, padding=1)   # +2 coordinate channels
        self.down = nn.Sequential(nn.Conv2d(channels, channels, 3, stride=2, padding=1), nn.ReLU(),
                                  nn.Conv2d(channels, channels, 3, stride=2, padding=1), nn.ReLU())
        self.screen_fc = nn.Linear(channels * 6 * 20, hidden)
        # the decoder's cells on the text rows the model may read get their current character (ids + 1;
        # 0 = hidden): without it a message row cell cannot tell a letter (cleared next step, almost
        # always) from a blank, while the copy prior already knows it. ``rep`` still reads language
        # through the text fields only.
        self.text_cells = (nn.Embedding(257, channels, padding_idx=0) if text_cells and self.text_fields
                           else None)
        parts = hidden
        if self.use_cursor:
            self.crop_conv = nn.Sequential(nn.Conv2d(emb, channels, 3, padding=1), nn.ReLU(),
                                           nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU())
            self.crop_fc = nn.Linear(channels * crop * crop, hidden // 2)
            parts += hidden // 2
        self.text = nn.ModuleDict({n: TextEncoder(fields[n].vocab_size, text_emb, text_hidden)
                                   for n in self.text_fields})
        parts += sum(t.out_dim for t in self.text.values())
        self.fuse = nn.Sequential(nn.Linear(parts, hidden), nn.ReLU())
        self.core = Core(hidden, hidden) if recurrent else None
        self.rep_dim = hidden
        coords = torch.stack(torch.meshgrid(torch.linspace(-1, 1, ROWS), torch.linspace(-1, 1, COLS),
                                            indexing="ij"))
        self.register_buffer("coords", coords, persistent=False)

    @staticmethod
    def wants(available: dict[str, str]) -> list[str]:
        return [n for n in ("tty_chars", "tty_colors", "tty_cursor", "message", "status") if n in available]

    @staticmethod
    def regions(target: str) -> dict[str, torch.Tensor]:
        """The screen's regions as row masks of a tty_chars target: the message row, the map rows
        between it and the status rows, the two status rows."""
        if target != "tty_chars":
            return {}
        rows = torch.arange(ROWS)[:, None].expand(ROWS, COLS)
        return {"map": (rows > 0) & (rows < STATUS_ROW), "message": rows == 0, "status": rows >= STATUS_ROW}

    def visible(self, obs: dict) -> torch.Tensor:
        """The screen's ids as the model may read them: -1 on the rows of a dropped text field."""
        ids = obs["tty_chars"].long().clone()
        if "message" not in self.text_fields:   # what the model may not read, it may not copy either
            ids[..., 0, :] = -1
        if "status" not in self.text_fields:
            ids[..., STATUS_ROW:, :] = -1
        return ids

    def copy_source(self, obs: dict, target: str):
        """The decoder's prior guess of the next screen: the current one, except (``message_prior=
        "blank"``) the message row, which NetHack clears at the next keypress nearly always (measured:
        4,990 of 5,003 shown messages in 12 walking games), so its prior is a blank row, with or without
        the message field (the guess says nothing of the message)."""
        if target != "tty_chars":
            return super().copy_source(obs, target)
        ids = self.visible(obs)
        if self.message_prior == "blank":
            ids[..., 0, :] = SPACE
        return ids

    def embed(self, obs: dict) -> torch.Tensor:
        chars = obs["tty_chars"].long()
        chars = chars.clone()
        chars[..., 0, :] = SPACE
        chars[..., STATUS_ROW:, :] = SPACE
        x = self.char_emb(chars)
        if self.use_colors:
            colors = obs["tty_colors"].long().clamp(0, COLOR_CLASSES - 1)
            x = torch.cat([x, self.color_emb(colors)], -1)
        return x  # [B, T, 24, 80, E]

    def forward(self, obs: dict, state=None, done=None) -> EncoderOutput:
        x = self.embed(obs)
        B, T = x.shape[:2]
        x = x.flatten(0, 1).permute(0, 3, 1, 2)                     # [N, E, 24, 80]
        N = x.shape[0]
        grid = torch.cat([x, self.coords.expand(N, -1, -1, -1)], 1)
        cells = F.relu(self.screen_conv(grid))                       # [N, C, 24, 80]
        feats = [F.relu(self.screen_fc(self.down(cells).flatten(1)))]
        if self.use_cursor:
            feats.append(F.relu(self.crop_fc(self.crop_conv(self._crop(x, obs["tty_cursor"])).flatten(1))))
        for n, enc in self.text.items():
            feats.append(encode_distinct(enc, obs[n].flatten(0, 1))[1])
        h = self.fuse(torch.cat(feats, -1)).view(B, T, -1)
        h, state = self.recur(h, state, done)
        if self.text_cells is not None:
            shown = self.visible(obs).flatten(0, 1) + 1
            shown[:, 1:STATUS_ROW] = 0
            cells = cells + self.text_cells(shown).permute(0, 3, 1, 2)
        return EncoderOutput(h, state, cells.view(B, T, *cells.shape[1:]))

    def _crop(self, x: torch.Tensor, cursor: torch.Tensor) -> torch.Tensor:
        """``crop x crop`` window of ``x [N, E, 24, 80]`` centred on each frame's cursor."""
        r = self.crop // 2
        pad = F.pad(x, (r, r, r, r))
        cur = cursor.reshape(-1, 2).long()
        rows = cur[:, 0].clamp(0, ROWS - 1)[:, None] + torch.arange(self.crop, device=x.device)
        cols = cur[:, 1].clamp(0, COLS - 1)[:, None] + torch.arange(self.crop, device=x.device)
        n = torch.arange(x.shape[0], device=x.device)[:, None, None]
        out = pad.permute(0, 2, 3, 1)[n, rows[:, :, None], cols[:, None, :]]  # [N, crop, crop, E]
        return out.permute(0, 3, 1, 2)
