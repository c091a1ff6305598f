"""Training frames per second of ``ldd-train rl`` (``--algo impala`` and ``--algo ppo``) against
Stable-Baselines3 PPO with the same encoder as its features extractor and the same number of
environments, in the same run, interleaved rounds (best round per system).

    python benchmarks/rl_speed.py [--envs messenger-stage1,rtfm-s1-v0] [--frames 4096] [--num-envs 8]
                                  [--actors 2] [--rounds 2] [--device cpu]

Every system trains the same feed-forward encoder (the registry's default for the environment's
fields, ``recurrent=False``: SB3's PPO has no recurrent state), unrolls of ``--unroll`` steps, PPO
with 4 epochs x 4 minibatches on both sides. IMPALA uses ``--actors`` processes of
``num_envs / actors`` environments each. Frames/s counts environment steps over the training
loop's wall time (setup, held-out evaluation and export excluded). Needs the ``bench`` extra
(``pip install stable-baselines3``). Last line: one JSON object with the ratios.
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

SETTINGS = {"recurrent": False}


def ours(env_id: str, algo: str, frames: int, num_envs: int, actors: int, unroll: int, device: str) -> float:
    from ldd_train.rl.config import RLConfig
    from ldd_train.rl.learners import train
    from ldd_train.runs import read_metrics
    out = Path(tempfile.mkdtemp(prefix=f"rl-speed-{algo}-"))
    try:
        impala = algo == "impala"
        cfg = RLConfig(env=env_id, algo=algo, out=str(out / "run"), frames=frames, unroll=unroll,
                       actors=actors if impala else 0,
                       envs_per_actor=num_envs // actors if impala else num_envs,
                       batch_size=num_envs // actors if impala else 0, ppo_epochs=4, ppo_minibatches=4,
                       eval_episodes=0, checkpoint_every=0, log_every=1_000_000, export=False, progress=False,
                       model_args=dict(SETTINGS), device=device)
        train(cfg)
        last = read_metrics(out / "run")[-1]
        return last["frames"] / last["elapsed_s"]
    finally:
        shutil.rmtree(out, ignore_errors=True)


def sb3(env_id: str, frames: int, num_envs: int, unroll: int, device: str) -> float:
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ldd_train.models import ENCODERS, default_encoder
    from ldd_train.rl import observations
    from ldd_train.rl.envs import make_env

    probe = make_env(env_id, "train")
    conv = observations.for_agent(probe, seed=0)
    example = conv([probe.reset(seed=0)[0]])
    keys = [k for k in example if k != "action_mask"]

    class Tokens(gym.ObservationWrapper):
        """Our observation converter, as SB3 needs it: a Dict of int64 Boxes."""

        def __init__(self, env):
            super().__init__(env)
            self.observation_space = gym.spaces.Dict({
                k: gym.spaces.Box(0, 1 << 20, tuple(example[k].shape[1:]), np.int64) for k in keys})

        def observation(self, obs):
            t = conv([obs])
            return {k: t[k][0].numpy().astype(np.int64) for k in keys}

    class Encoder(BaseFeaturesExtractor):
        def __init__(self, space):
            name = default_encoder({n: f.kind for n, f in conv.fields.items()})
            enc = ENCODERS[name](conv.fields, **SETTINGS)
            super().__init__(space, enc.rep_dim)
            self.enc = enc

        def forward(self, obs):
            out = self.enc({k: obs[k].long().unsqueeze(1) for k in keys}, None, None)
            return out.rep[:, 0]

    venv = DummyVecEnv([lambda: Tokens(make_env(env_id, "train")) for _ in range(num_envs)])
    model = PPO("MultiInputPolicy", venv, n_steps=unroll, batch_size=unroll * num_envs // 4, n_epochs=4,
                policy_kwargs={"features_extractor_class": Encoder, "net_arch": {"pi": [], "vf": []},
                               "share_features_extractor": True}, device=device, seed=0, verbose=0)
    t = time.perf_counter()
    model.learn(total_timesteps=frames)
    return model.num_timesteps / (time.perf_counter() - t)


def _opt(default, text: str):
    return field(default=default, metadata={"help": text})


@dataclass
class BenchConfig:
    """What to measure; every field is the command-line option of the same name."""

    envs: str = _opt("messenger-stage1,rtfm-s1-v0", "comma-separated environment ids")
    frames: int = _opt(4096, "training frames per system and round")
    num_envs: int = _opt(8, "environments per system (IMPALA splits them over its actors)")
    actors: int = _opt(2, "IMPALA actor processes")
    unroll: int = _opt(16, "steps per unroll (PPO: per rollout)")
    rounds: int = _opt(2, "interleaved rounds; the best round per system counts")
    device: str = _opt("cpu", "learner device")
    threads: int = _opt(1, "torch threads of the learner (SB3: the same)")


def parse_args() -> BenchConfig:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for f in fields(BenchConfig):
        ap.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default,
                        help=f.metadata["help"] + " (default: %(default)s)")
    a = BenchConfig(**vars(ap.parse_args()))
    if a.num_envs % a.actors:
        ap.error("--num-envs must be a multiple of --actors")
    return a


def main() -> None:
    a = parse_args()
    torch.set_num_threads(a.threads)
    result = {"frames": a.frames, "num_envs": a.num_envs, "actors": a.actors, "unroll": a.unroll,
              "device": a.device, "threads": a.threads, "cpus": torch.get_num_threads(), "envs": {}}
    for env_id in [e for e in a.envs.split(",") if e]:
        best = {"impala": 0.0, "ppo": 0.0, "sb3_ppo": 0.0}
        for r in range(a.rounds):
            for name in ("impala", "ppo", "sb3_ppo"):
                fps = (sb3(env_id, a.frames, a.num_envs, a.unroll, a.device) if name == "sb3_ppo" else
                       ours(env_id, name, a.frames, a.num_envs, a.actors, a.unroll, a.device))
                best[name] = max(best[name], fps)
                print(f"{env_id:18s} round {r + 1}: {name:8s} {fps:8.1f} frames/s", flush=True)
        ratios = {"impala_vs_sb3": best["impala"] / best["sb3_ppo"],
                  "ppo_vs_sb3": best["ppo"] / best["sb3_ppo"]}
        print(f"{env_id:18s} best: impala {best['impala']:.1f}, ppo {best['ppo']:.1f}, sb3 ppo "
              f"{best['sb3_ppo']:.1f} frames/s; impala/sb3 {ratios['impala_vs_sb3']:.2f}x, ppo/sb3 "
              f"{ratios['ppo_vs_sb3']:.2f}x", flush=True)
        result["envs"][env_id] = {**{k: round(v, 1) for k, v in best.items()},
                                  **{k: round(v, 3) for k, v in ratios.items()}}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
