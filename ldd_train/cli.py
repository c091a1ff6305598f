"""`ldd-train`: training commands. Thin: parse options into the command's config and call the loop.

Errors: every command is a :class:`Command`: a bad setting (``ConfigError``) is a usage error (exit 2);
bad input (``InputError``, a refused model file, a dataset ``ldd_data`` refuses) and OS errors are one
``Error: PATH: problem`` line and exit 1, as in ``ldd-data``. Ranges are click types made from the
config's field metadata."""
import json
import logging

import click

from ldd_data import cli as data_cli

from . import __version__
from .config import ConfigError, InputError, PretrainConfig, click_options, from_options
from .loops.commands import commands as demonstration_commands
from .analysis.compare import CompareConfig
from .rl.config import RLConfig


class Command(data_cli.Command):
    """A command whose expected failures end as one line, never a traceback: a ``ConfigError`` is a
    usage error (exit 2); ldd_train's ``InputError``, a refused model file, ``ldd_data``'s own errors
    (a dataset it refuses, a held lock) and OS errors are ``Error: PATH: problem`` and exit 1."""

    def usage_errors(self):
        return (ConfigError,)

    def input_errors(self):
        from .runs import UnsafeFileError  # runs imports torch: only when a command fails
        return (InputError, UnsafeFileError, *super().input_errors())

    def os_error(self, e: OSError, ctx: click.Context) -> str:
        if e.errno is None and e.filename is None:  # ours: the message names its path already
            return str(e)
        return super().os_error(e, ctx)


class Group(click.Group):
    command_class = Command


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="ldd-train")
def main():
    """Dynamics pretraining and its evaluation, inverse dynamics and behavioural cloning, RL with or
    without the pretrained teacher, and the comparison of runs, on ldd datasets and environments."""
    # diagnostics (each module's logging.getLogger(__name__)) to stderr; results go to stdout
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")


@main.command()
@click_options(PretrainConfig)
@click.option("--resume", is_flag=True, help="continue the run in --out from its last checkpoint")
@click.option("--make", "make_dataset", is_flag=True,
              help="a registry --dataset that is missing is first built with its recipe "
                   "(pipelines/datasets.toml)")
def pretrain(resume, make_dataset, **options):
    """Train a dynamics model (next-observation prediction) on a dataset; the result is the teacher
    (RUN_DIR/teacher.pt) of the RL phase. Works under torchrun (DDP).

    The progress bar: acc is next-observation cell accuracy, copy what copying the last frame scores
    on the same cells (acc starts at the decoder's prior by design: "no change", and for NetHack a
    cleared message row), chg the accuracy on the cells that change (copying gets 0 there), map the
    map rows' acc/copy, eval the last held-out acc/copy (step 0: the untrained model). metrics.csv
    adds the message and status rows (docs/training.md)."""
    from .loops.pretrain import pretrain as run

    cfg, changes = from_options(PretrainConfig, options)
    if not cfg.dataset and not resume:
        raise click.UsageError("--dataset is required (a registry name, a path or a Hub repo id)")
    if resume and not cfg.out:
        raise click.UsageError("--resume needs --out RUN_DIR")
    if make_dataset:
        from .registry import make
        make(cfg.dataset)
    result = run(cfg, resume=resume, changed=set(changes))  # errors: Command
    if result.get("rank", 0) == 0:
        click.echo(json.dumps(result, default=str))


@main.command()
@click.option("--model", "model_path", required=True,
              help="teacher file (RUN_DIR/teacher.pt) or checkpoint directory (RUN_DIR/checkpoints/<step>)")
@click.option("--dataset", required=True, help="registry name, dataset directory or Hub repo id")
@click.option("--batches", type=click.IntRange(1), default=16, show_default=True,
              help="random windows batches to score")
@click.option("--batch-size", type=click.IntRange(1), default=16, show_default=True)
@click.option("--seq-len", type=click.IntRange(1), default=None,
              help="transitions per window (default: the training run's)")
@click.option("--split", default=None, help="only this split of the dataset")
@click.option("--seed", type=click.IntRange(0), default=1, show_default=True)
def evaluate(model_path, dataset, batches, batch_size, seq_len, split, seed):
    """Next-observation accuracy of a trained model on a dataset (cell, changed-cell, and the copy
    baseline on the same cells). Prints one JSON object."""
    from .loops.evaluate import evaluate_teacher
    res = evaluate_teacher(model_path, dataset, batches, batch_size, seq_len, split=split, seed=seed)
    click.echo(json.dumps(res))


@main.command()
@click_options(RLConfig)
@click.option("--resume", is_flag=True, help="continue the run in --out from its last checkpoint")
def rl(resume, **options):
    """Reinforcement learning on an ldd environment, with or without the teacher of `ldd-train
    pretrain` (--method rl | ldd | ldd-no-init | ldd-no-distill | reward). Writes RUN_DIR/config.json,
    metrics.csv, eval.csv, tb/, checkpoints/ and, at the end, policy.pt2."""
    from .rl.impala import ActorError
    from .rl.learners import train

    cfg, changes = from_options(RLConfig, options)
    if resume and not cfg.out:
        raise click.UsageError("--resume needs --out RUN_DIR")
    if not cfg.env and not resume:
        raise click.UsageError("--env is required (an ldd_envs id, e.g. messenger-stage1)")
    try:
        result = train(cfg, resume=resume, changed=set(changes))
    except ActorError as e:   # its traceback is the message
        raise InputError(str(e)) from None
    click.echo(json.dumps(result, default=str))


@main.command("evaluate-policy")
@click.option("--policy", required=True, help="exported policy (RUN_DIR/policy.pt2), or expert / random")
@click.option("--env", "env_id", required=True, help="environment id")
@click.option("--episodes", default=200, show_default=True, help="held-out episodes (fixed seeds)")
@click.option("--split", default="test", show_default=True, help="environment split")
@click.option("--seed", default=0, show_default=True)
@click.option("--envs", "n_envs", default=16, show_default=True, help="environments played at once")
@click.option("--env-arg", "env_args", multiple=True, help="environment argument KEY=VALUE (JSON values)")
def evaluate_policy(policy, env_id, episodes, split, seed, n_envs, env_args):
    """Win rate (95% Wilson interval), mean return and episode length of a policy on held-out
    episodes, played greedily and sampled. Prints one JSON object."""
    from .config import _parse_kv
    from .rl.learners import evaluate_policy as run
    res = run(policy, env_id, episodes, split=split, seed=seed, env_args=_parse_kv(env_args, "--env-arg"),
              n_envs=n_envs)
    click.echo(json.dumps(res))


@main.command()
@click.argument("runs", nargs=-1, required=True)
@click_options(CompareConfig, skip=("runs",))
def compare(runs, **options):
    """Learning curves (PNG + SVG, 95% bands over seeds) and a table of final and area-under-curve
    IQM with stratified-bootstrap intervals (rliable) from RL and pretraining RUN_DIRs (or folders of
    them), grouped by method; writes OUT/report.md and OUT/report.json (docs/analysis.md)."""
    from .analysis.compare import compare as run
    from .analysis.compare import summary_line

    cfg, _ = from_options(CompareConfig, {**options, "runs": ",".join(runs)})
    click.echo(summary_line(run(cfg), cfg.out))


for _command in demonstration_commands(Command):  # idm, bc: ldd_train/loops/commands.py
    main.add_command(_command)

if __name__ == "__main__":
    main()
