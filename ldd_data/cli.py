"""`ldd-data`: ingest, inspect, validate and export datasets. Thin: parse, call, print.

Errors: every command runs through :class:`Command`, which turns the project's own errors (bad input,
a refused dataset, a held lock) and OS errors (no space, read-only, not a directory) into one
``Error: PATH: problem`` line and exit 1; bad options are click's usage errors (exit 2). Ranges are
click types (``--workers 0`` is refused naming the option).

The commands that need environments (``ingest rollouts``) are added by ``ldd_envs.commands``, whose
``main`` (this group, completed) is the ``ldd-data`` console script: ldd_data never imports
ldd_envs or ldd_train.
"""
from __future__ import annotations

import errno
import json
import sys
from pathlib import Path

import click

from . import __version__
from .sources.report import IngestReport

PATH_PARAMS = ("out", "dataset")  # named in an OS error that carries no path of its own


def _project_errors() -> tuple[type[BaseException], ...]:
    """The errors that mean bad input or a refused operation, not a bug (imported when needed)."""
    from .format.files import DatasetError
    from .format.schema import SchemaError
    from .sources.alfworld.alfred import AlfredError
    from .sources.alfworld.record import AlfworldUnavailable
    from .sources.alfworld.traces import TraceError
    from .sources.nethack.nld import NldError
    from .sources.nethack.xlogfile import XlogfileError
    from .sources.touchdown.graph import GraphError
    from .sources.touchdown.ingest import RouteError
    from .sources.touchdown.views import SegmentationError
    from .sources.ttyrec.container import TtyrecError
    return (DatasetError, SchemaError, AlfredError, AlfworldUnavailable, TraceError, XlogfileError,
            GraphError, RouteError, SegmentationError, TtyrecError, NldError)


def os_error_message(e: OSError, where: str | None = None) -> str:
    """``PATH: problem`` for an OS error; ``where`` names the path when the error has none."""
    what = e.strerror or str(e) or type(e).__name__
    what = what[:1].lower() + what[1:]
    if e.errno == errno.ENOSPC:
        what += " (the disk is full)"
    if e.filename is not None and e.filename2 is not None:
        return f"{e.filename} -> {e.filename2}: {what}"
    if e.filename is not None:
        return f"{e.filename}: {what}"
    return f"{where}: {what}" if where else what


class Command(click.Command):
    """A command whose expected failures end as one ``Error:`` line and exit 1, never a traceback.
    Other packages' CLIs subclass it (``ldd_train.cli``) and add their own error types."""

    def usage_errors(self) -> tuple[type[Exception], ...]:
        """Errors that are a usage error (exit 2)."""
        return ()

    def input_errors(self) -> tuple[type[Exception], ...]:
        """Errors whose message is the whole story (one ``Error:`` line, exit 1)."""
        return _project_errors()

    def os_error(self, e: OSError, ctx: click.Context) -> str:
        where = next((str(ctx.params[k]) for k in PATH_PARAMS if ctx.params.get(k)), None)
        return os_error_message(e, where)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except self.usage_errors() as e:
            raise click.UsageError(str(e), ctx) from None
        except OSError as e:
            raise click.ClickException(self.os_error(e, ctx)) from None
        except self.input_errors() as e:
            raise click.ClickException(str(e)) from None


class Group(click.Group):
    """The ``ldd-data`` groups: their commands are :class:`Command` s and their subgroups Groups."""

    command_class = Command
    group_class = type  # subgroups are of this class too


# Paths of the options: --out is a directory (click refuses a file there, naming the option).
OUT_DIR = click.Path(file_okay=False)


def check_split(ctx, param, value):
    """--split: the format's one split-name rule (a split is also a folder name)."""
    from .format.schema import split_problem
    if value is not None and split_problem(value):
        raise click.BadParameter(split_problem(value))
    return value


def _open(path):
    from . import open as open_dataset
    return open_dataset(path)  # a DatasetError becomes the Error: line (Command)


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"]})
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
    from .sources.tty import terminal_sizes
    if sizes := terminal_sizes(ds.episodes):  # recordings: the terminal each game was played in
        click.echo("terminal sizes: " + ", ".join(f"{k} ({n} episode{'s' * (n != 1)})"
                                                  for k, n in sizes.items()))
    click.echo("fields:")
    for f in ds.fields:
        click.echo(f"  {f.name:<16} {f.kind:<7} {f.dtype:<8} {list(f.shape)!s:<10} {f.description}")
    from .show import label_set_lines
    for line in label_set_lines(ds):
        click.echo(line)


@main.command()
@click.argument("dataset")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.option("--plot", type=click.Path(dir_okay=False), default=None,
              help="Also draw OUT.png (or .svg): episode lengths, per-split counts, top tokens.")
def stats(dataset, as_json, plot):
    """Counts, episode lengths, per-field statistics and bytes on disk."""
    from .stats import dataset_stats, format_stats
    if plot and not plot.lower().endswith((".png", ".svg")):
        raise click.BadParameter(f"{plot}: a .png or .svg file", param_hint="--plot")
    s = dataset_stats(_open(dataset))
    click.echo(json.dumps(s, ensure_ascii=False) if as_json else format_stats(s))
    if plot:
        from .stats_plot import plot_stats
        click.echo(f"wrote {plot_stats(s, plot)}", err=as_json)


@main.command()
@click.argument("dataset")
@click.option("--no-checksums", is_flag=True, help="Skip hashing the data files (sizes are still checked).")
def validate(dataset, no_checksums):
    """Check schema, offsets, lengths and checksums; exit 1 listing every problem."""
    from .backends import local_reason, missing_path
    from .validate import validate as run
    if not Path(dataset).exists():  # validate reads local folders only: say so in one line
        raise missing_path(dataset, local_reason(dataset) or "validate reads local folders only")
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
@click.option("--step", type=click.IntRange(min=0), default=0, show_default=True,
              help="Step within the episode.")
@click.option("--png", type=click.Path(dir_okay=False), default=None,
              help="Also draw the step into this PNG file (as `render` does).")
@click.option("--labels", default=None,
              help="Label set NAME: its pseudo-action and confidence beside the action.")
def show(dataset, episode_id, step, png, labels):
    """Print one step: screens and grids as text, then its language fields."""
    from .show import render_step
    ds = _open(dataset)
    try:
        click.echo(render_step(ds, episode_id, step, labels=labels))
        if png:
            from .render import render as draw
            click.echo(f"wrote {draw(ds, episode_id, png, steps=str(step))['path']}")
    except (KeyError, IndexError) as e:
        raise click.ClickException(str(e.args[0] if e.args else e)) from None
    except ValueError as e:  # a damaged shard the format layer reports as such
        raise click.ClickException(f"{dataset}: {e}") from None


@main.command()
@click.argument("dataset")
@click.option("--episode", "episode_id", type=int, required=True, help="Episode id.")
@click.option("--steps", default=None, help="A:B (B excluded), A: (to the end) or A; default: step 0.")
@click.option("--out", required=True, type=click.Path(dir_okay=False),
              help="FILE.png (one step), FILE.gif or FILE.mp4 (one frame per step; mp4 needs ldd[video]).")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=4.0, show_default=True,
              help="Frames per second of a GIF or MP4.")
@click.option("--font-size", type=click.IntRange(min=6, max=48), default=14, show_default=True,
              help="Terminal font size in points (a cell is about 0.6 x 1.2 of it in pixels).")
def render(dataset, episode_id, steps, out, fps, font_size):
    """Draw steps of an episode: NetHack screens as a terminal shows them, grids as coloured cells
    with a legend, the language fields as a caption."""
    from .render import render as draw
    ds = _open(dataset)
    try:
        r = draw(ds, episode_id, out, steps=steps, fps=fps, size=font_size)
    except (KeyError, IndexError) as e:
        raise click.ClickException(str(e.args[0] if e.args else e)) from None
    except ValueError as e:
        raise click.ClickException(str(e)) from None
    click.echo(f"{r['path']}: {r['frames']} frame{'s' if r['frames'] != 1 else ''} "
               f"(steps {r['steps'][0]}..{r['steps'][1] - 1}), {r['width']}x{r['height']} pixels")


@main.command("export-hf")
@click.argument("dataset")
@click.argument("out", type=OUT_DIR)
def export_hf(dataset, out):
    """Write DATASET as a Hub-ready folder OUT (Parquet + dataset card)."""
    from .hub import export_hf as run
    ds = _open(dataset)
    rows = run(ds, out, progress=True)
    parts = ", ".join(f"{k} {v}" for k, v in rows.items())
    click.echo(f"exported {sum(rows.values())} steps ({parts}) to {out}; "
               f"load with datasets.load_dataset({out!r}) or upload with huggingface_hub.upload_large_folder")


@main.command()
@click.argument("dataset")
@click.option("--model", "model_dir", required=True,
              help="Labelling model: a run directory of ldd-train idm (its labeller.json names "
                   "the labeller).")
@click.option("--name", required=True, help="Label set name (labels/NAME/; read back with labels=NAME).")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="This process, or Ray tasks, one shard each (RAY_ADDRESS: a cluster; docs/cluster.md).")
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
              help="CPUs of the local Ray that --engine ray starts (a cluster uses its own).")
def label(dataset, model_dir, name, engine, workers):
    """Infer DATASET's actions with a model into the label set NAME (resumable; the steps are never
    rewritten). Prints one JSON object."""
    from .label import label_dataset, open_labeller
    click.echo(json.dumps(label_dataset(dataset, name, open_labeller(model_dir), progress=True, engine=engine,
                                        workers=workers), default=str))


def codec_option(f):
    """--codec, shared by every ingest command (``ldd_envs.commands`` uses it too)."""
    from .format.chunk_codecs import DEFAULT_CODEC, WRITE_CODECS  # Zarr v3 core codecs only
    return click.option("--codec", type=click.Choice(WRITE_CODECS), default=DEFAULT_CODEC, show_default=True,
                        help="Chunk codec of the dense arrays, both Zarr v3 core codecs: blosc (LZ4 "
                             "inside) reads fastest, zstd is ~2.3x smaller.")(f)


def inputs_options(f):
    """--allow-empty and --follow-symlinks, shared by the ingest commands that search directories."""
    f = click.option("--follow-symlinks", is_flag=True,
                     help="Follow symlinks that lead out of an input directory (else they are ignored, "
                          "and listed in the report).")(f)
    return click.option("--allow-empty", is_flag=True,
                        help="An input directory with nothing to ingest is a warning only (else exit 1).")(f)


def report_and_exit(report: IngestReport, out: str) -> None:
    """How every ingest command ends: problems, failed and ignored inputs and warnings on stderr, one
    line on stdout, exit 1 when anything failed (after every good input was ingested)."""
    for p in report.problems:
        click.echo(f"problem: {p}", err=True)
    for error in report.failures():
        click.echo(f"failed: {error}", err=True)
    for why in report.ignored():
        click.echo(f"ignored: {why}", err=True)
    for w in report.warnings():
        click.echo(f"warning: {w}", err=True)
    click.echo(report.headline(out))
    if report.any_failed:
        sys.exit(1)


@main.group()  # ldd_envs.commands adds `rollouts` (ldd_data may not import ldd_envs)
def ingest():
    """Convert native sources into a dataset."""


@ingest.command("ttyrec")
@click.argument("sources", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--out", required=True, type=OUT_DIR, help="Dataset directory (created, or resumed).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Parallel worker processes.")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True)
@click.option("--split", default="train", show_default=True, callback=check_split)
@click.option("--salt", default="ldd", show_default=True, help="Salt of the player-name pseudonyms.")
@click.option("--threads/--no-threads", default=True, show_default=True,
              help="Helper threads in each worker, for work that releases the GIL: decompressing the "
                   "next game, writing each shard behind the conversion (compressing, encoding). The "
                   "dataset is the same either way.")
@click.option("--steps", type=click.Choice(["record", "keypress"]), default="record", show_default=True,
              help="One step per terminal-output record, or per logged key (the screen shown when it "
                   "was pressed, NLE's convention; v2/v3 files).")
@click.option("--screen", type=click.Choice(["24x80", "native"]), default="24x80", show_default=True,
              help="Grids of NLE's 24x80 (each terminal's top-left corner), or as large as the largest "
                   "terminal of the games (each blank-padded). The language is read off the whole "
                   "terminal either way.")
@inputs_options
@codec_option
def ingest_ttyrec(sources, out, workers, engine, split, salt, threads, steps, screen, allow_empty,
                  follow_symlinks, codec):
    """NetHack recordings (files or directories: public-server, NLE, loose) into a dataset.

    Writes OUT/ingest-report.json; exits 1 when any game failed, after ingesting every good one.
    Run it again to skip what is in and retry what failed.
    """
    from .sources.nethack import recordings
    report = recordings.ingest_ttyrec(sources, out, workers=workers, engine=engine, split=split, salt=salt,
                                      progress=True, threads=threads, codec=codec,
                                      follow_symlinks=follow_symlinks, allow_empty=allow_empty, steps=steps,
                                      screen=screen)
    report_and_exit(report, out)


@ingest.command("nld")
@click.argument("db", type=click.Path(exists=True, dir_okay=False))
@click.option("--out", required=True, type=OUT_DIR, help="Dataset directory (created, or resumed).")
@click.option("--dataset", "nld_dataset", default=None,
              help="Dataset name in the database (default: its only one).")
@click.option("--root", type=click.Path(exists=True, file_okay=False), default=None,
              help="Where the recordings are (default: the root the database records).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Parallel worker processes.")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True)
@click.option("--split", default="train", show_default=True, callback=check_split)
@click.option("--salt", default="ldd", show_default=True, help="Salt of the player-name pseudonyms.")
@click.option("--steps", type=click.Choice(["record", "keypress"]), default="record", show_default=True,
              help="As for `ingest ttyrec`.")
@codec_option
def ingest_nld(db, out, nld_dataset, root, workers, engine, split, salt, steps, codec):
    """The games of an nle.dataset database (ttyrecs.db of NLD-AA / NLD-NAO, as nle.dataset.populate_db
    makes it) into a dataset, reading the files where they are: the episodes `ingest ttyrec` makes of
    the same files. Writes OUT/ingest-report.json."""
    from .sources.nethack.nld import ingest_nld as run
    report = run(db, out, dataset=nld_dataset, root=root, workers=workers, engine=engine, split=split,
                 salt=salt, steps=steps, codec=codec, progress=True)
    report_and_exit(report, out)


@ingest.command("alfworld")
@click.argument("roots", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--out", required=True, type=OUT_DIR, help="Dataset directory (created, or resumed).")
@click.option("--split", default=None, callback=check_split,
              help="Override the split (default: ALFRED's folder, a trace's split, else train).")
@click.option("--action-free/--with-actions", default=True, show_default=True,
              help="Store no actions (the format is action-free first, as `ingest rollouts`); "
                   "--with-actions keeps the expert's commands / PDDL plan.")
@inputs_options
@codec_option
def ingest_alfworld(roots, out, split, action_free, allow_empty, follow_symlinks, codec):
    """ALFRED traj_data.json trees and ALFWorld .jsonl traces into a dataset (docs/alfworld.md).

    Writes OUT/ingest-report.json; exits 1 when any file failed, after ingesting every good one.
    """
    from .sources import alfworld
    report = alfworld.ingest_alfworld(list(roots), out, split=split, action_free=action_free, progress=True,
                                      codec=codec, allow_empty=allow_empty, follow_symlinks=follow_symlinks)
    report_and_exit(report, out)


@ingest.command("touchdown")
@click.argument("paths", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--graph", "graph_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="Folder with nodes.txt and links.txt.")
@click.option("--segmentation", default=None, type=click.Path(exists=True, dir_okay=False),
              help="maj_ds_a10.npz-style maps (one 47x128 class map per panorama): adds views and captions.")
@click.option("--split", default=None, callback=check_split,
              help="Override the split (default: from each file name).")
@click.option("--out", required=True, type=OUT_DIR, help="Dataset directory (created, or resumed).")
@click.option("--allow-empty", is_flag=True,
              help="A routes file with no route is a warning only (else exit 1).")
@codec_option
def ingest_touchdown(paths, graph_dir, segmentation, split, out, allow_empty, codec):
    """Touchdown routes (official JSON lines) into a dataset (docs/touchdown.md).

    Routes that name an unknown panorama or take an unlinked step are reported and skipped.
    Writes OUT/ingest-report.json; exits 1 when any route failed, after ingesting every good one.
    """
    from .sources import touchdown
    report = touchdown.ingest_touchdown(list(paths), graph_dir, out, segmentation=segmentation, split=split,
                                        progress=True, codec=codec, allow_empty=allow_empty)
    report_and_exit(report, out)


# One default for a NetHack game's length, here and in `ingest rollouts --env nethack` (ldd_envs)
NETHACK_MAX_STEPS = 1000


@main.group()
def record():
    """Record games in their native format (for demos, tests and benchmarks)."""


@record.command("nethack")
@click.option("--episodes", type=click.IntRange(min=1), required=True)
@click.option("--out", required=True, type=OUT_DIR,
              help="Directory for nle.<pid>.<n>.ttyrec3.bz2 and nle.<pid>.xlogfile.")
@click.option("--policy", type=click.Choice(["random", "walk"]), default="walk", show_default=True)
@click.option("--max-steps", type=click.IntRange(min=1), default=NETHACK_MAX_STEPS, show_default=True,
              help="Stop a game after this many steps (it still gets an xlogfile row).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seeds the policy (NetHackChallenge refuses game seeds).")
def record_nethack(episodes, out, policy, max_steps, seed):
    """Play NetHackChallenge-v0 (human monk) and save ttyrec3 + xlogfile, every game listed."""
    from .sources.nethack.record import record as run
    games = run(out, episodes, policy, seed, max_steps, progress=True)
    ended = sum(g["ended"] for g in games)
    stopped = len(games) - ended
    click.echo(f"{out}: {len(games)} games recorded ({ended} ended by the game, {stopped} stopped at "
               f"{max_steps} steps), {sum(g['steps'] for g in games)} steps (game actions; `ingest ttyrec` "
               f"counts frames, the terminal-output records, which can be more: a step may print several)")


@record.command("alfworld")
@click.option("--episodes", type=click.IntRange(min=1), required=True)
@click.option("--out", required=True, type=click.Path(dir_okay=False),
              help="JSON-lines trace file (appended to).")
@click.option("--data", default=None, help="ALFWorld game files (default: $ALFWORLD_DATA).")
@click.option("--split", default="train", show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--max-steps", type=click.IntRange(min=1), default=50, show_default=True)
def record_alfworld(episodes, out, data, split, seed, max_steps):
    """Play ALFWorld text games with the handcoded expert and write traces (needs ldd[alfworld] and
    the game files)."""
    from .sources.alfworld import record_alfworld as run
    games = run(episodes, out, data=data, split=split, seed=seed, max_steps=max_steps, progress=True)
    won = sum(bool(g.get("won")) for g in games)
    click.echo(f"{out}: {len(games)} games recorded ({won} won by the expert)")


if __name__ == "__main__":
    main()
