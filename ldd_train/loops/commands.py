"""The ``ldd-train idm`` and ``ldd-train bc`` commands (options generated from their configs); the
group in ``ldd_train/cli.py`` adds them. Loops are imported when a command runs (torch is slow to
import), so ``ldd-train --help`` stays fast."""
from __future__ import annotations

import json

import click

from ..config import click_options, from_options
from .configs import BcConfig, IdmConfig


def commands(command_class: type[click.Command]) -> list[click.Command]:
    """The commands, each of ``command_class`` (the group's: one ``Error:`` line per expected failure)."""

    @click.command("idm", cls=command_class)
    @click_options(IdmConfig)
    @click.option("--resume", is_flag=True, help="continue the run in --out from its last checkpoint")
    def idm(resume, **options):
        """Fit an inverse-dynamics model (frames t and t+1 and the episode's language -> the action
        between them) on a dataset with logged actions; RUN_DIR is then a --model of ldd-data label.
        Prints one JSON object (held-out accuracy against the majority-action baseline)."""
        from .idm import train_idm
        cfg, changes = from_options(IdmConfig, options)
        _require(cfg.dataset, cfg.out, resume)
        click.echo(json.dumps(train_idm(cfg, resume=resume, changed=set(changes)), default=str))

    @click.command("bc", cls=command_class)
    @click_options(BcConfig)
    @click.option("--resume", is_flag=True, help="continue the run in --out from its last checkpoint")
    def bc(resume, **options):
        """Behavioural cloning: the RL agent trained by cross-entropy on a dataset's logged actions or a
        label set's (--labels NAME); RUN_DIR/agent.pt is a valid ldd-train rl --init. Prints one JSON
        object (held-out action accuracy; with --env, the clone's win rate)."""
        from .bc import train_bc
        cfg, changes = from_options(BcConfig, options)
        _require(cfg.dataset, cfg.out, resume)
        click.echo(json.dumps(train_bc(cfg, resume=resume, changed=set(changes)), default=str))

    return [idm, bc]


def _require(dataset: str, out: str, resume: bool) -> None:
    if not dataset and not resume:
        raise click.UsageError("--dataset is required (a registry name, a path or a Hub repo id)")
    if resume and not out:
        raise click.UsageError("--resume needs --out RUN_DIR")
