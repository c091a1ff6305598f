"""`ldd-train`: training commands (pretrain, RL, labelling) arrive with their issues."""
import click

from . import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="ldd-train")
def main():
    """Dynamics pretraining, inverse-dynamics labelling and RL baselines on ldd datasets."""


if __name__ == "__main__":
    main()
