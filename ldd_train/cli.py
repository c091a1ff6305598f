"""`ldd-train`: training commands. Thin: parse options into the command's config and call the loop."""
import json
import sys

import click

from . import __version__
from .config import PretrainConfig, click_options, from_options


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="ldd-train")
def main():
    """Dynamics pretraining, inverse-dynamics labelling and RL baselines on ldd datasets."""


@main.command()
@click_options(PretrainConfig)
@click.option("--resume", is_flag=True, help="continue the run in --out from its last checkpoint")
def pretrain(resume, **options):
    """Train a dynamics model (next-observation prediction) on a dataset; the result is the teacher
    (RUN_DIR/teacher.pt) of the RL phase. Works under torchrun (DDP)."""
    from .loops.pretrain import pretrain as run

    cfg, changes = from_options(PretrainConfig, options)
    if not cfg.dataset and not resume:
        raise click.UsageError("--dataset is required (a registry name, a path or a Hub repo id)")
    if resume and not cfg.out:
        raise click.UsageError("--resume needs --out RUN_DIR")
    try:
        result = run(cfg, resume=resume, changed=set(changes))
    except (FileNotFoundError, FileExistsError, KeyError, ValueError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        click.echo(f"ldd-train pretrain: {msg}", err=True)
        sys.exit(2)
    if result.get("rank", 0) == 0:
        click.echo(json.dumps(result, default=str))


@main.command()
@click.option("--model", "model_path", required=True, help="teacher file (RUN_DIR/teacher.pt)")
@click.option("--dataset", required=True, help="registry name, dataset directory or Hub repo id")
@click.option("--batches", default=16, show_default=True, help="random windows batches to score")
@click.option("--batch-size", default=16, show_default=True)
@click.option("--seq-len", type=int, default=None, help="transitions per window (default: the training run's)")
@click.option("--split", default=None, help="only this split of the dataset")
@click.option("--seed", default=1, show_default=True)
def evaluate(model_path, dataset, batches, batch_size, seq_len, split, seed):
    """Next-observation accuracy of a trained model on a dataset (cell, changed-cell, and the copy
    baseline on the same cells). Prints one JSON object."""
    from .loops.evaluate import evaluate_teacher
    try:
        res = evaluate_teacher(model_path, dataset, batches, batch_size, seq_len, split=split, seed=seed)
    except (FileNotFoundError, KeyError, ValueError) as e:
        click.echo(f"ldd-train evaluate: {e.args[0] if isinstance(e, KeyError) and e.args else e}", err=True)
        sys.exit(2)
    click.echo(json.dumps(res))


if __name__ == "__main__":
    main()
