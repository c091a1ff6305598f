"""``ldd-train pretrain --objective vae``: the reconstruction through the latent beats each cell's most
frequent symbol on held-out episodes, and the teacher file it writes starts ``ldd-train rl --init``
(its encoder, copied into a fresh agent)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from ldd_data import Episode, FieldSpec, TrajectoryWriter
from ldd_train.cli import main as train_main
from ldd_train.config import PretrainConfig
from ldd_train.loops.pretrain import pretrain
from ldd_train.models import load_teacher
from ldd_train.models.agent_file import init_agent, load_init
from ldd_train.runs import read_metrics


def tiles(path, episodes: int = 200, seed: int = 0) -> str:
    """Frames of two halves, each of a colour drawn from four: no cell has a symbol it keeps more than
    about a quarter of the time, yet two numbers say the whole frame."""
    rng = np.random.default_rng(seed)
    with TrajectoryWriter(path, fields=[FieldSpec("grid", "uint8", (6, 6), "grid", "colours 1-4")],
                          name="tiles") as w:
        for i in range(episodes):
            g = np.zeros((4, 6, 6), np.uint8)
            for t in range(4):
                a, b = rng.integers(1, 5, 2)
                g[t, :, :3], g[t, :, 3:] = a, b
            w.add_episode(Episode(steps={"grid": g}, source="tiles", split="dev" if i % 5 == 0 else "train"))
    return str(path)


@pytest.fixture(scope="module")
def vae_run(tmp_path_factory):
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("vae")
    small = {"layers": 1, "hidden": 32, "channels": 16, "emb": 16, "recurrent": False}
    cfg = PretrainConfig(dataset=tiles(d / "tiles"), out=str(d / "run"), objective="vae", steps=200,
                         batch_size=16, seq_len=4, lr=3e-3, eval_every=100, eval_batches=4, progress=False,
                         model_args=small,
                         head_args={"latent": 8, "hidden": 32})
    return d, pretrain(cfg)


def test_vae_beats_the_per_cell_mode_on_held_out_data(vae_run):
    d, res = vae_run
    ev = res["eval"]
    assert ev["baseline_acc"] < 0.4 and ev["cell_acc"] >= ev["baseline_acc"] + 0.4, ev
    assert ev["kl"] > 0.5                                      # the latent is used, not collapsed
    rows = [r for r in read_metrics(d / "run") if r["split"] == "eval"]
    assert [r["step"] for r in rows] == [100, 200]
    res2 = CliRunner().invoke(train_main, ["pretrain", "--dataset", str(d / "tiles"), "--out", str(d / "run"),
                                           "--objective", "dynamics", "--resume"])
    assert res2.exit_code == 2 and "objective" in res2.output  # a run keeps its objective


def test_vae_teacher_file_initialises_an_agent(vae_run):
    d, _ = vae_run
    model, extra = load_teacher(d / "run" / "teacher.pt")
    assert extra["objective"] == "vae" and extra["vae"]["spec"]["kind"] == "vae"
    init = load_init(d / "run", n_actions=5)
    assert init.info["kind"] == "teacher" and init.info["objective"] == "vae"
    agent = init_agent(init, model.fields, 5)
    want = {k: v for k, v in extra["vae"]["state_dict"].items() if k.startswith("encoder.")}
    got = agent.state_dict()
    assert want and all(torch.equal(got[k], v) for k, v in want.items())
