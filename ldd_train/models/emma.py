"""EMMA (Hanjie et al. 2021, "Grounding language to entities and dynamics"), the Messenger model, as an
encoder of the registry (``--model emma``), so pretraining, RL and distillation use it as any other.

Each entity on the grid looks for its description in the manual: its embedding is the query of a
dot-product attention whose keys and values come from the manual's text encoding; the attended value
is placed on the entity's cell, the agent's cells get the agent's own embedding (it reads no text),
and a convolution and an MLP turn the grid of placed vectors into ``rep``. The placed vectors are
the ``cells`` a dynamics decoder refines.

The manual arrives in one of two layouts:

* ``[L]`` token ids (what ``WindowStream`` and the RL observation converter give: the sentences of a
  Messenger manual joined into one text, punctuation dropped by the tokenizer): every token is a key,
  with the features of a bidirectional GRU over the whole manual, so a token's key carries its
  neighbourhood; an entity's weights over the tokens of one sentence add up to its weight on it;
* ``[S, L]`` (one row of ids per sentence), or ``[L]`` with the field ``manual_sentence_len [S]``
  (words per sentence, which the ``messenger-*-upstream`` environments and their datasets give):
  upstream's layout: the manual is cut into its sentences (at most ``sentence_width`` words each),
  each sentence's key and value are attention-pooled over its tokens (a learned score per token,
  softmax over the sentence), and the entity attends over the S sentences.

Text encoders: ``text_encoder="learned"`` (embedding + bi-GRU, trained with the rest; the default,
as no pretrained model can be downloaded here) or ``"bert"`` with ``bert_path`` (a local folder that
``transformers`` loads with ``local_files_only=True``) and ``vocab_path`` (the dataset vocabulary's
JSON, ``{"tokens": [...]}`` as ``ldd_train.data.vocab`` writes it, or a list of words): each of our
word ids is split into the model's word pieces once, the pieces run through the model, and a word's
feature is the mean of its pieces'. The BERT weights stay frozen (``bert_trainable=False``) as
upstream keeps them. Memory: ``history`` (upstream: 3) stacks the placed grids of the last steps on
the conv's channels (carried in the state, emptied at an episode's end), and ``recurrent`` adds an
LSTM core (upstream has none: ``recurrent=False history=3`` is upstream's shape); the defaults are one
frame and the core, as the other encoders. The text encoder is learned by default.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from .base import Core, Encoder, EncoderOutput, FieldInfo, TextEncoder, encode_distinct

AVATAR_IDS = (15, 16)   # Messenger's agent without / with the message (ldd_envs.messenger.vocab)
SENTENCE_FIELD = "manual_sentence_len"


def split_sentences(ids: torch.Tensor, lengths: torch.Tensor, width: int) -> torch.Tensor:
    """Token ids [N, L] of sentences laid end to end, and their word counts [N, S] -> [N, S, width] ids,
    one sentence a row (cut at ``width``; 0 = padding, also where the manual was cut short)."""
    N, L = ids.shape
    lengths = lengths.long()
    start = torch.cumsum(lengths, 1) - lengths
    offset = torch.arange(width, device=ids.device)
    pos = start.unsqueeze(-1) + offset                                      # [N, S, width]
    valid = (offset < lengths.unsqueeze(-1)) & (pos < L)
    out = ids.gather(1, pos.clamp(max=L - 1).flatten(1)).view(*pos.shape)
    return out * valid


class LearnedText(nn.Module):
    """Token ids [N, L] -> features [N, L, D], mask [N, L] (embedding + bi-GRU)."""

    def __init__(self, vocab_size: int, emb: int, hidden: int):
        super().__init__()
        self.enc = TextEncoder(vocab_size, emb, hidden)
        self.out_dim = self.enc.out_dim

    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feats, _, mask = encode_distinct(self.enc, ids)
        return feats, mask


def _words(vocab_path, vocab_size: int) -> list[str]:
    """Our id -> word table: ``[pad, unk] + tokens`` of a vocabulary JSON file, or a given word list."""
    if isinstance(vocab_path, (list, tuple)):
        words = list(vocab_path)
    else:
        path = Path(vocab_path)
        try:
            words = ["<pad>", "<unk>"] + list(json.loads(path.read_text())["tokens"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: not a vocabulary file with a 'tokens' list ({e})") from None
    if len(words) != vocab_size:
        raise ValueError(f"vocab_path: {len(words)} ids, the manual field has {vocab_size}: "
                         "pass the vocabulary the data was tokenised with")
    return words


class LocalBertText(nn.Module):
    """Our token ids -> features of a local BERT-like model (``transformers``), mean over word pieces."""

    def __init__(self, path: str, vocab_path, vocab_size: int, trainable: bool = False, max_pieces: int = 4):
        super().__init__()
        try:
            from transformers import AutoModel, AutoTokenizer  # optional: only this text encoder needs it
        except ImportError:
            raise ImportError("text_encoder='bert' needs the transformers package "
                              "(pip install 'ldd[bert]')") from None
        if not Path(path).is_dir():
            raise ValueError(f"bert_path {path}: no such folder (a local model folder is needed; "
                             "nothing is downloaded)")
        tok = AutoTokenizer.from_pretrained(path, local_files_only=True)
        self.model = AutoModel.from_pretrained(path, local_files_only=True)
        self.trainable = trainable
        if not trainable:
            self.model.requires_grad_(False)
        pad, unk = tok.pad_token_id or 0, tok.unk_token_id
        table = torch.full((vocab_size, max_pieces), -1, dtype=torch.long)
        for i, w in enumerate(_words(vocab_path, vocab_size)):
            if i == 0:
                continue  # padding: no pieces
            pieces = [unk] if i == 1 else tok(w, add_special_tokens=False)["input_ids"][:max_pieces] or [unk]
            table[i, :len(pieces)] = torch.tensor(pieces)
        self.register_buffer("pieces", table, persistent=False)
        self.cls, self.sep, self.pad = tok.cls_token_id, tok.sep_token_id, pad
        self.limit = int(getattr(self.model.config, "max_position_embeddings", 512))
        self.out_dim = int(self.model.config.hidden_size)

    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        N, L = ids.shape
        mask = ids != 0
        pc = self.pieces[ids.clamp(0, len(self.pieces) - 1)]                  # [N, L, P], -1 = none
        valid = (pc >= 0) & mask.unsqueeze(-1)
        # pack each row's pieces after [CLS]; position of piece (l, p) in the packed row
        pos = valid.flatten(1).cumsum(1).view_as(valid)                       # 1-based, after CLS
        count = valid.flatten(1).sum(1)
        width = min(int(count.max().item()) + 2 if N else 2, self.limit)
        keep = valid & (pos < width - 1)
        seq = torch.full((N, width), self.pad, dtype=torch.long, device=ids.device)
        rows = torch.arange(N, device=ids.device).view(N, 1, 1).expand_as(pc)
        seq[rows[keep], pos[keep]] = pc[keep]
        seq[:, 0] = self.cls
        n = (count + 1).clamp(max=width - 1)
        seq[torch.arange(N, device=ids.device), n] = self.sep
        att = torch.arange(width, device=ids.device).unsqueeze(0) <= n.unsqueeze(1)
        with torch.set_grad_enabled(self.trainable and torch.is_grad_enabled()):
            hid = self.model(input_ids=seq, attention_mask=att.long()).last_hidden_state   # [N, width, Hb]
        g = hid.gather(1, (pos * keep).flatten(1).unsqueeze(-1).expand(-1, -1, hid.shape[-1]))
        g = g.view(N, L, -1, hid.shape[-1]) * keep.unsqueeze(-1)
        feats = g.sum(2) / keep.sum(2, keepdim=True).clamp(min=1)
        return feats, mask & keep.any(-1)


class EmmaEncoder(Encoder):
    name = "emma"

    def __init__(self, fields: dict[str, FieldInfo], grid: str | None = None, manual: str = "manual",
                 emb: int = 64, text_emb: int = 64, text_hidden: int = 64, channels: int = 64,
                 kernel: int = 2, hidden: int = 128, recurrent: bool = True,
                 avatar_ids: tuple[int, ...] = AVATAR_IDS,
                 text_encoder: str = "learned", bert_path: str | None = None, vocab_path=None,
                 bert_trainable: bool = False, sentence_field: str | None = None, sentence_width: int = 32,
                 history: int = 1):
        super().__init__()
        grids = [n for n, f in fields.items() if f.kind == "grid" and f.classes > 0]
        grid = grid or (grids[0] if grids else None)
        if grid is None or grid not in fields:
            raise ValueError(f"the emma encoder needs a grid field of symbol ids; fields: {list(fields)}")
        if manual not in fields or fields[manual].kind not in ("text", "episode_text"):
            raise ValueError(f"the emma encoder needs the manual as a text field {manual!r}; "
                             f"fields: {list(fields)}")
        self.grid, self.manual = grid, manual
        info, text = fields[grid], fields[manual]
        self.shape = tuple(info.shape)
        self.depth = info.shape[2] if len(info.shape) == 3 else 1
        self.classes = info.classes
        if sentence_field is None and SENTENCE_FIELD in fields and len(text.shape) == 1:
            sentence_field = SENTENCE_FIELD                        # given: cut the manual into sentences
        if sentence_field is not None and sentence_field not in fields:
            raise ValueError(f"sentence_field {sentence_field!r} is not among the fields {list(fields)}")
        self.sentence_field, self.sentence_width = sentence_field, int(sentence_width)
        self.sentences = len(text.shape) == 2 or sentence_field is not None
        self.inputs = (grid, manual) + ((sentence_field,) if sentence_field else ())
        self.sprite = nn.Embedding(self.classes, emb, padding_idx=0)
        self.register_buffer("avatar", torch.tensor([a for a in avatar_ids if a < self.classes] or [-1]),
                             persistent=False)
        if text_encoder == "learned":
            self.text = LearnedText(text.vocab_size, text_emb, text_hidden)
        elif text_encoder == "bert":
            if not bert_path or vocab_path is None:
                raise ValueError("text_encoder='bert' needs bert_path (a local model folder) and vocab_path")
            self.text = LocalBertText(bert_path, vocab_path, text.vocab_size, bert_trainable)
        else:
            raise ValueError(f"text_encoder {text_encoder!r}: use 'learned' or 'bert'")
        d = self.text.out_dim
        self.key, self.value = nn.Linear(d, emb), nn.Linear(d, emb)
        self.key_score, self.value_score = nn.Linear(d, 1), nn.Linear(d, 1)   # sentence pooling
        if int(history) < 1:
            raise ValueError(f"history {history}: the number of frames the conv reads is at least 1")
        self.history = int(history)
        self.conv = nn.Conv2d(emb * self.history, channels, kernel)
        H, W = self.shape[:2]
        self.mlp = nn.Sequential(nn.Linear(channels * (H - kernel + 1) * (W - kernel + 1), hidden),
                                 nn.LeakyReLU())
        self.core = Core(hidden, hidden) if recurrent else None
        self.scale = math.sqrt(emb)
        self.rep_dim, self.cell_dim = hidden, emb

    @staticmethod
    def wants(available: dict[str, str]) -> list[str]:
        """The first grid, the manual and, when there, the words per manual sentence."""
        grids = [n for n, k in available.items() if k == "grid"]
        return (grids[:1] + [n for n in ("manual",) if available.get(n) in ("text", "episode_text")]
                + [n for n in (SENTENCE_FIELD,) if n in available])

    def keys_values(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Manual ids [N, L] or [N, S, L] -> keys, values [N, K, E] and a mask [N, K] (K: tokens or
        sentences)."""
        if not self.sentences:
            feats, mask = self.text(ids)
            return self.key(feats), self.value(feats), mask
        N, S, L = ids.shape
        feats, mask = self.text(ids.reshape(N * S, L))
        m = mask.unsqueeze(-1)
        pool_k = torch.softmax(self.key_score(feats).masked_fill(~m, -1e9), 1) * m
        pool_v = torch.softmax(self.value_score(feats).masked_fill(~m, -1e9), 1) * m
        keys = (pool_k * self.key(feats)).sum(1).view(N, S, -1)
        values = (pool_v * self.value(feats)).sum(1).view(N, S, -1)
        return keys, values, mask.any(-1).view(N, S)

    def attend(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs`` with [N, ...] tensors -> placed cell vectors [N, E, H, W] and the attention weights
        [N, H, W, C, K] of every grid layer's occupant over the manual's K keys (0 where no entity)."""
        g = obs[self.grid].long()
        if g.dim() == 3:
            g = g.unsqueeze(-1)
        g = g.clamp(0, self.classes - 1)                                     # [N, H, W, C]
        e = self.sprite(g)                                                   # [N, H, W, C, E]
        is_avatar = torch.isin(g, self.avatar)
        is_entity = (g > 0) & ~is_avatar
        manual = obs[self.manual].long()
        if self.sentence_field is not None:
            manual = split_sentences(manual, obs[self.sentence_field], self.sentence_width)
        keys, values, kmask = self.keys_values(manual)
        N, H, W, C, E = e.shape
        scores = torch.einsum("nhwce,nke->nhwck", e, keys) / self.scale
        scores = scores.masked_fill(~kmask.view(N, 1, 1, 1, -1), -1e9)
        any_text = kmask.any(-1).view(N, 1, 1, 1, 1)                      # no manual: attend nothing
        weights = torch.softmax(scores, -1) * (is_entity.unsqueeze(-1) & any_text)
        read = torch.einsum("nhwck,nke->nhwce", weights, values)
        placed = read * is_entity.unsqueeze(-1) + e * is_avatar.unsqueeze(-1)
        occupied = (is_entity | is_avatar).sum(-1, keepdim=True).clamp(min=1)
        cells = placed.sum(-2) / occupied                                    # mean over occupied layers
        return cells.permute(0, 3, 1, 2), weights

    def initial_state(self, batch_size: int, device=None):
        """The core's state; with ``history > 1`` also the placed grids of the last ``history - 1``
        steps ``[B, history - 1, E, H, W]`` (zeros at an episode's start)."""
        core = super().initial_state(batch_size, device)
        if self.history == 1:
            return core
        H, W = self.shape[:2]
        return core, torch.zeros(batch_size, self.history - 1, self.cell_dim, H, W, device=device)

    def stack_frames(self, cells: torch.Tensor, past: torch.Tensor | None, done):
        """cells [B, T, E, H, W] -> each step's last ``history`` grids, oldest first, on the channels
        [B, T, history * E, H, W], and the history to carry on (emptied after a ``done`` step)."""
        B, T = cells.shape[:2]
        hist = past if past is not None else cells.new_zeros(B, self.history - 1, *cells.shape[2:])
        out = []
        for t in range(T):
            out.append(torch.cat([*hist.unbind(1), cells[:, t]], 1))
            hist = torch.cat([hist[:, 1:], cells[:, t:t + 1]], 1)
            if done is not None:
                hist = hist * (~done[:, t]).to(hist.dtype).view(B, 1, 1, 1, 1)
        return torch.stack(out, 1), hist

    def forward(self, obs: dict, state=None, done=None) -> EncoderOutput:
        B, T = obs[self.grid].shape[:2]
        flat = {n: obs[n].flatten(0, 1) for n in self.inputs}
        cells, _ = self.attend(flat)
        cells = cells.view(B, T, *cells.shape[1:])
        x, core_state = cells, state
        if self.history > 1:
            core_state, past = state if state is not None else (None, None)
            x, past = self.stack_frames(cells, past, done)
        h = F.leaky_relu(self.conv(x.flatten(0, 1))).flatten(1)
        h = self.mlp(h).view(B, T, -1)
        h, core_state = self.recur(h, core_state, done)
        return EncoderOutput(h, core_state if self.history == 1 else (core_state, past), cells)
