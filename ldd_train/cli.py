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


if __name__ == "__main__":
    main()
