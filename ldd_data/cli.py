"""`ldd-data`: ingest, inspect, validate and export datasets. Thin: parse, call, print."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from . import __version__


def _open(path):
    from . import open as open_dataset
    from .format.files import DatasetError
    try:
        return open_dataset(path)
    except DatasetError as e:
        raise click.ClickException(str(e)) from None


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="ldd-data")
def main():
    """Demonstrations from their native formats into one action-free trajectory format."""


@main.command()
@click.argument("dataset")
def info(dataset):
    """Name, format, fields, splits and counts of DATASET."""
    ds = _open(dataset)
    m = ds.manifest
    click.echo(f"{m['name']}  format {m['format_version']}  made by ldd {m['created_by']['version']}  "
               f"commit {m.get('commit', '-')}  updated {m.get('updated_at', '-')}")
    click.echo(f"{ds.num_episodes} episodes, {ds.num_steps} steps, {len(m['sources'])} source files")
    for s, c in m["counts"]["splits"].items():
        click.echo(f"  split {s:<12} {c['episodes']:>8} episodes {c['steps']:>12} steps")
    click.echo("fields:")
    for f in ds.fields:
        click.echo(f"  {f.name:<16} {f.kind:<7} {f.dtype:<8} {str(list(f.shape)):<10} {f.description}")


@main.command()
@click.argument("dataset")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def stats(dataset, as_json):
    """Counts, episode lengths, per-field statistics and bytes on disk."""
    from .stats import dataset_stats, format_stats
    s = dataset_stats(_open(dataset))
    click.echo(json.dumps(s, ensure_ascii=False) if as_json else format_stats(s))


@main.command()
@click.argument("dataset")
@click.option("--no-checksums", is_flag=True, help="Skip hashing the data files (sizes are still checked).")
def validate(dataset, no_checksums):
    """Check schema, offsets, lengths and checksums; exit 1 listing every problem."""
    from .validate import validate as run
    rep = run(dataset, checksums=not no_checksums, progress=sys.stderr.isatty())
    for w in rep.warnings:
        click.echo(f"warning: {w}", err=True)
    for p in rep.problems:
        click.echo(f"problem: {p}", err=True)
    if rep.problems:
        click.echo(f"{dataset}: {len(rep.problems)} problems", err=True)
        sys.exit(1)
    click.echo(f"{dataset}: ok ({rep.checked_files} files{'' if no_checksums else ' checksummed'})")


@main.command()
@click.argument("dataset")
@click.option("--episode", "episode_id", type=int, required=True, help="Episode id.")
@click.option("--step", type=int, default=0, show_default=True, help="Step within the episode.")
def show(dataset, episode_id, step):
    """Print one step: screens and grids as text, then its language fields."""
    from .show import render_step
    ds = _open(dataset)
    try:
        click.echo(render_step(ds, episode_id, step))
    except (KeyError, IndexError) as e:
        raise click.ClickException(str(e.args[0] if e.args else e)) from None


@main.command("export-hf")
@click.argument("dataset")
@click.argument("out")
def export_hf(dataset, out):
    """Write DATASET as a Hub-ready folder OUT (Parquet + dataset card)."""
    from .hub import export_hf as run
    ds = _open(dataset)
    rows = run(ds, out, progress=True)
    click.echo(f"exported {sum(rows.values())} steps ({', '.join(f'{k} {v}' for k, v in rows.items())}) to {out}; "
               f"load with datasets.load_dataset({out!r}) or upload with huggingface_hub.upload_large_folder")


def _codec_option(f):
    """--codec, shared by every ingest command."""
    return click.option("--codec", type=click.Choice(["lz4", "zstd"]), default="lz4", show_default=True,
                        help="Chunk codec of the dense arrays: lz4 reads ~4x faster, zstd is ~2.5x smaller.")(f)


@main.group()
def ingest():
    """Convert native sources into a dataset."""


@ingest.command("rollouts")
@click.option("--env", "env_id", required=True, help="Environment id (rtfm-*, messenger-*, nethack; see ldd_envs).")
@click.option("--policy", default="expert", show_default=True,
              help="expert (scripted oracle), random, a policy the environment offers (nethack: walk), "
                   "or the path of an exported policy (torch.export).")
@click.option("--episodes", type=int, required=True)
@click.option("--split", default="train", show_default=True, help="Split of the environment's games / manuals.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--max-steps", type=int, default=None, help="Stop an episode after this many actions.")
@click.option("--workers", type=int, default=1, show_default=True)
@click.option("--action-free/--with-actions", default=True, show_default=True,
              help="Leave the policy's actions out (the paper's demonstrations are action-free).")
@click.option("--out", required=True, help="Dataset directory (created, or resumed).")
@_codec_option
def ingest_rollouts(env_id, policy, episodes, split, seed, max_steps, workers, action_free, out, codec):
    """Play a policy in an environment and write its episodes (resumable: written slots are skipped)."""
    from ldd_envs.rollouts import REPORT, ingest_rollouts as run
    try:
        r = run(env_id, out, episodes, policy=policy, split=split, seed=seed, max_steps=max_steps,
                action_free=action_free, workers=workers, progress=True, codec=codec)
    except (KeyError, ValueError) as e:
        raise click.ClickException(str(e.args[0] if e.args else e)) from None
    s = r["summary"]
    win = "-" if s["win_rate"] is None else f"{s['win_rate']:.3f}"
    click.echo(f"{out}: {s['ok']} episodes written ({s['steps']} steps, win rate {win}), {s['skipped']} already there; "
               f"report: {Path(out) / REPORT}")
    if r["problems"]:
        for p in r["problems"]:
            click.echo(f"problem: {p}", err=True)
        sys.exit(1)


@ingest.command("ttyrec")
@click.argument("sources", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--out", required=True, help="Dataset directory (created, or resumed).")
@click.option("--workers", type=int, default=1, show_default=True, help="Parallel worker processes.")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True)
@click.option("--split", default="train", show_default=True)
@click.option("--salt", default="ldd", show_default=True, help="Salt of the player-name pseudonyms.")
@click.option("--prefetch/--no-prefetch", default=True, show_default=True,
              help="Each worker decompresses its next game on a second thread while converting the current one.")
@_codec_option
def ingest_ttyrec(sources, out, workers, engine, split, salt, prefetch, codec):
    """NetHack recordings (files or directories: public-server, NLE, loose) into a dataset.

    Writes OUT/ingest-report.json; exits 1 when any game failed, after ingesting every good one.
    Run it again to skip what is in and retry what failed.
    """
    from .sources.nethack.recordings import REPORT, ingest_ttyrec as run
    r = run(sources, out, workers=workers, engine=engine, split=split, salt=salt, progress=True, prefetch=prefetch,
            codec=codec)
    s = r["summary"]
    for p in r["problems"]:
        click.echo(f"problem: {p}", err=True)
    for e in r["sources"]:
        if e["status"] == "failed":
            click.echo(f"failed: {e['error']}", err=True)
    rate = s["frames"] / s["seconds"] if s["seconds"] else 0.0
    click.echo(f"{out}: {s['games']} games: {s['ok']} ingested, {s['skipped']} already in, {s['failed']} failed; "
               f"{s['frames']} frames in {s['seconds']:.1f} s ({rate:,.0f} frames/s); report: {Path(out) / REPORT}")
    if s["failed"] or r["problems"]:
        sys.exit(1)


@ingest.command("alfworld")
@click.argument("roots", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--out", required=True, help="Dataset directory (created, or resumed).")
@click.option("--split", default=None, help="Override the split (default: ALFRED's folder, a trace's split, else train).")
@click.option("--action-free", is_flag=True, help="Store no actions (the expert's commands / PDDL plan stay out of steps).")
@_codec_option
def ingest_alfworld(roots, out, split, action_free, codec):
    """ALFRED traj_data.json trees and ALFWorld .jsonl traces into a dataset (docs/alfworld.md).

    Writes OUT/ingest-report.json; exits 1 when any file failed, after ingesting every good one.
    """
    from .sources.alfworld import REPORT, ingest_alfworld as run
    r = run(list(roots), out, split=split, action_free=action_free, progress=True, codec=codec)
    _report_and_exit(r, out, REPORT, "steps")


@ingest.command("touchdown")
@click.argument("paths", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--graph", "graph_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="Folder with nodes.txt and links.txt.")
@click.option("--segmentation", default=None, type=click.Path(exists=True, dir_okay=False),
              help="maj_ds_a10.npz-style maps (one 47x128 class map per panorama): adds views and captions.")
@click.option("--split", default=None, help="Override the split (default: from each file name).")
@click.option("--out", required=True, help="Dataset directory (created, or resumed).")
@_codec_option
def ingest_touchdown(paths, graph_dir, segmentation, split, out, codec):
    """Touchdown routes (official JSON lines) into a dataset (docs/touchdown.md).

    Routes that name an unknown panorama or take an unlinked step are reported and skipped.
    Writes OUT/ingest-report.json; exits 1 when any route failed, after ingesting every good one.
    """
    from .sources.touchdown import ingest_touchdown as run
    from .sources.touchdown.ingest import REPORT
    r = run(list(paths), graph_dir, out, segmentation=segmentation, split=split, progress=True, codec=codec)
    _report_and_exit(r, out, REPORT, "steps")


def _report_and_exit(r: dict, out: str, report_name: str, unit: str) -> None:
    s = r["summary"]
    for p in r.get("problems", []):
        click.echo(f"problem: {p}", err=True)
    for e in r["sources"]:
        if e["status"] == "failed":
            click.echo(f"failed: {e['error']}", err=True)
    n = s.get(unit, 0)
    click.echo(f"{out}: {s['ok']} ingested, {s['skipped']} already in, {s['failed']} failed; {n} {unit}; "
               f"report: {Path(out) / report_name}")
    if s["failed"] or r.get("problems"):
        sys.exit(1)


@main.group()
def record():
    """Record games in their native format (for demos, tests and benchmarks)."""


@record.command("nethack")
@click.option("--episodes", type=int, required=True)
@click.option("--out", required=True, help="Directory for nle.<pid>.<n>.ttyrec3.bz2 and nle.<pid>.xlogfile.")
@click.option("--policy", type=click.Choice(["random", "walk"]), default="walk", show_default=True)
@click.option("--max-steps", type=int, default=1000, show_default=True,
              help="Stop a game after this many steps (it still gets an xlogfile row).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the policy (NetHackChallenge refuses game seeds).")
def record_nethack(episodes, out, policy, max_steps, seed):
    """Play NetHackChallenge-v0 (human monk) and save ttyrec3 + xlogfile, every game listed."""
    from .sources.nethack.record import record as run
    games = run(out, episodes, policy, seed, max_steps, progress=True)
    ended = sum(g["ended"] for g in games)
    click.echo(f"{out}: {len(games)} games recorded ({ended} ended by the game, {len(games) - ended} stopped at "
               f"{max_steps} steps), {sum(g['steps'] for g in games)} steps")


@record.command("alfworld")
@click.option("--episodes", type=int, required=True)
@click.option("--out", required=True, help="JSON-lines trace file (appended to).")
@click.option("--data", default=None, help="ALFWorld game files (default: $ALFWORLD_DATA).")
@click.option("--split", default="train", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--max-steps", type=int, default=50, show_default=True)
def record_alfworld(episodes, out, data, split, seed, max_steps):
    """Play ALFWorld text games with the handcoded expert and write traces (needs ldd[alfworld] and the game files)."""
    from .sources.alfworld import AlfworldUnavailable, record_alfworld as run
    try:
        games = run(episodes, out, data=data, split=split, seed=seed, max_steps=max_steps, progress=True)
    except AlfworldUnavailable as e:
        raise click.ClickException(str(e)) from None
    won = sum(bool(g.get("won")) for g in games)
    click.echo(f"{out}: {len(games)} games recorded ({won} won by the expert)")


if __name__ == "__main__":
    main()
