"""The ``ldd-data`` program: ``ldd_data``'s commands plus those that need environments.

Packages import downwards only: ``ldd_data`` (format, sources) <- ``ldd_envs`` (environments,
experts, the rollout recorder) <- ``ldd_train``. ``ingest rollouts`` plays an environment, so it
lives here, in the package that owns environments, and is added to ``ldd_data.cli``'s ``ingest``
group; the ``ldd-data`` console script is this module's ``main``. ``ldd_data.cli.main`` on its
own has every other command.
"""
from __future__ import annotations

import json

import click

from ldd_data import cli as data_cli
from ldd_data.render_grid import register_names

from . import rollouts
from .rtfm.env import ENTITY_NAMES, RtfmEnv

# `ldd-data render` legends: RTFM's grid description points here rather than listing its 103 names
register_names(RtfmEnv.fields[0], ENTITY_NAMES)

main = data_cli.main


@click.command("rollouts", cls=data_cli.Command)
@click.option("--env", "env_id", required=True,
              help="Environment id (rtfm-*, messenger-*, nethack; see ldd_envs).")
@click.option("--policy", default="expert", show_default=True,
              help="expert (scripted oracle), random, a policy the environment offers (nethack: walk), "
                   "or the path of an exported policy (torch.export).")
@click.option("--episodes", type=click.IntRange(min=1), required=True)
@click.option("--split", default="train", show_default=True,
              help="Split of the environment's games / manuals.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--max-steps", type=click.IntRange(min=1), default=None,
              help=f"Stop an episode after this many actions (default: {data_cli.NETHACK_MAX_STEPS} for "
                   f"nethack, as `record nethack`; the environment's own limit otherwise).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="Local worker processes, or Ray tasks (RAY_ADDRESS: a cluster; see docs/cluster.md).")
@click.option("--action-free/--with-actions", default=True, show_default=True,
              help="Leave the policy's actions out (the paper's demonstrations are action-free).")
@click.option("--env-arg", "env_args", multiple=True, metavar="KEY=VALUE",
              help="Environment argument (JSON value, else a string), e.g. "
                   "text_path=../shared/data/messenger; repeatable. Part of each episode's slot key, so "
                   "other arguments record other episodes.")
@click.option("--out", required=True, type=data_cli.OUT_DIR, help="Dataset directory (created, or resumed).")
@data_cli.codec_option
def ingest_rollouts(env_id, policy, episodes, split, seed, max_steps, workers, engine, env_args, action_free,
                    out, codec):
    """Play a policy in an environment and write its episodes (resumable: written slots are skipped)."""
    if max_steps is None and env_id.startswith("nethack"):  # NetHack games have no length of their own
        max_steps = data_cli.NETHACK_MAX_STEPS
    try:
        report = rollouts.ingest_rollouts(env_id, out, episodes, policy=policy, split=split, seed=seed,
                                          max_steps=max_steps, action_free=action_free, workers=workers,
                                          progress=True, codec=codec, engine=engine,
                                          env_kwargs=parse_env_args(env_args))
    except (KeyError, ValueError) as e:
        raise click.ClickException(str(e.args[0] if e.args else e)) from None
    data_cli.report_and_exit(report, out)


def parse_env_args(items) -> dict:
    out = {}
    for it in items:
        key, eq, value = it.partition("=")
        if not eq or not key:
            raise click.BadParameter(f"{it!r} is not KEY=VALUE", param_hint="--env-arg")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


data_cli.ingest.add_command(ingest_rollouts)

if __name__ == "__main__":
    main()
