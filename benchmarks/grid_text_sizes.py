"""grid_text's size presets (small, paper) on rtfm-simple-v0: parameter counts and frames/s.

    OMP_NUM_THREADS=1 python benchmarks/grid_text_sizes.py [--rounds 3] [--device cpu]

For each preset, with and without the cell_words input: parameters of the encoder and of the whole
dynamics model (encoder + decoder of the next symbols grid), then in interleaved rounds (median):
training frames/s (forward + backward + Adam step of the dynamics loss on ``--batch`` windows of
``--seq`` steps, as pretraining runs) and acting frames/s (one step of 32 environments, no gradient, as
RL's actors run). Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from torch.nn import functional as F

VARIANTS = (("small", True), ("small", False), ("paper", True), ("paper", False))


def batch(conv, env, n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """``n`` observations of random play, converted."""
    import ldd_envs
    pol = ldd_envs.make_policy("random", env, seed=seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for i in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(pol.act(obs, env))
        if term or trunc:
            obs, _ = env.reset(seed=seed + i + 1)
    return conv(out)


def build(fields, size: str, words: bool, device):
    from ldd_train.models import DynamicsModel
    torch.manual_seed(0)
    return DynamicsModel("grid_text", fields, "symbols", {"size": size, "words": words}).to(device)


def train_fps(model, x, B: int, T: int, reps: int, device) -> float:
    obs = {k: v[:B * T].reshape(B, T, *v.shape[1:]).to(device) for k, v in x.items() if k in model.inputs}
    target = x["symbols"][:B * T].reshape(B, T, *x["symbols"].shape[1:]).long().to(device)
    opt = torch.optim.Adam(model.parameters(), 1e-4)

    def step():
        logits, _ = model(obs)
        loss = F.cross_entropy(logits[:, :-1].reshape(-1, logits.shape[-1]), target[:, 1:].reshape(-1))
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()
    _sync(device)
    t = time.perf_counter()
    for _ in range(reps):
        step()
    _sync(device)
    return reps * B * T / (time.perf_counter() - t)


def act_fps(model, x, E: int, reps: int, device) -> float:
    obs = {k: v[:E].unsqueeze(1).to(device) for k, v in x.items() if k in model.inputs}
    state = model.initial_state(E, device)
    with torch.no_grad():
        model.encoder(obs, state)
        _sync(device)
        t = time.perf_counter()
        for _ in range(reps):
            model.encoder(obs, state)
        _sync(device)
    return reps * E / (time.perf_counter() - t)


def _sync(device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--seq", type=int, default=17)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    import ldd_envs
    from ldd_train.rl.observations import for_agent
    device = torch.device(args.device)
    env = ldd_envs.make("rtfm-simple-v0")
    conv = for_agent(env, vocab_episodes=50)
    x = batch(conv, env, max(args.batch * args.seq, 32))
    models = {f"{s}{'' if w else '-nowords'}": build(conv.fields, s, w, device) for s, w in VARIANTS}
    res: dict[str, float] = {}
    for name, m in models.items():
        res[f"{name}_encoder_params"] = sum(p.numel() for p in m.encoder.parameters())
        res[f"{name}_model_params"] = sum(p.numel() for p in m.parameters())
        print(f"{name:<16} encoder {res[f'{name}_encoder_params']:>10,} parameters, "
              f"dynamics model {res[f'{name}_model_params']:>10,}", flush=True)
    train = {n: [] for n in models}
    act = {n: [] for n in models}
    for _ in range(args.rounds):
        for name, m in models.items():
            train[name].append(train_fps(m, x, args.batch, args.seq, args.reps, device))
            act[name].append(act_fps(m, x, 32, args.reps * 4, device))
    for name in models:
        res[f"{name}_train_fps"] = float(np.median(train[name]))
        res[f"{name}_act_fps"] = float(np.median(act[name]))
        tr, ac = res[f"{name}_train_fps"], res[f"{name}_act_fps"]
        print(f"{name:<16} train {tr:>9,.0f} frames/s   act {ac:>9,.0f} frames/s", flush=True)
    res["ratio_paper_vs_small_train"] = res["paper_train_fps"] / res["small_train_fps"]
    res["ratio_small_words_vs_nowords_train"] = res["small_train_fps"] / res["small-nowords_train_fps"]
    print(f"paper / small training frames/s: {res['ratio_paper_vs_small_train']:.2f}; small with / without "
          f"words: {res['ratio_small_words_vs_nowords_train']:.2f}")
    print(json.dumps({"device": str(device), **{k: round(v, 4) for k, v in res.items()}}))


if __name__ == "__main__":
    main()
