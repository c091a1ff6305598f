"""The docs run as written: every fenced ```python block of README.md and docs/*.md, and every shell
line of the README's "Using it", so that docs and behaviour cannot drift apart.

Python blocks run one by one, each in a fresh temporary directory beside a link to `../shared` (so the
relative paths the docs use resolve), in-process with a fresh namespace. A block controls this with
comment lines at its top:

    # doc-test: skip (<reason>)          first line: the block is not run (an API sketch, a GPU-only call)
    # doc-test: small <old> -> <new>     the text <old> is replaced by <new> before running (sizes)

A block that names a dataset of `FIXTURES` (e.g. "data/nethack-walk", which the README makes with
`ingest rollouts` just above) gets a small one made for it.

The "Using it" lines run in order in one temporary directory (`ldd-data` and `ldd-train` in-process,
`python`/`bash` lines as scripts), each with the small sizes of `SMALL`; a line the table does not
know runs as written. Inputs the README takes from elsewhere (Touchdown routes, ALFWorld's json_2.1.1)
are made small here first.
"""
from __future__ import annotations

import json
import os
import re
import runpy
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
GRAPH = SHARED / "data" / "touchdown"
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
DIRECTIVE = re.compile(r"#\s*doc-test:\s*(\w+)\s*(.*)$")


# ------------------------------------------------------------------------------------------ python blocks
def python_blocks() -> list[tuple[str, str]]:
    """(id "file:line", code) of every fenced python block."""
    out = []
    for path in DOCS:
        lines = path.read_text(encoding="utf-8").splitlines()
        i = 0
        while i < len(lines):
            if re.match(r"^\s*```python\s*$", lines[i]):
                start, body = i + 1, []
                i += 1
                while i < len(lines) and not re.match(r"^\s*```\s*$", lines[i]):
                    body.append(lines[i])
                    i += 1
                out.append((f"{path.relative_to(REPO)}:{start}", "\n".join(body) + "\n"))
            i += 1
    return out


def directives(code: str) -> tuple[str | None, list[tuple[str, str]]]:
    """(the skip reason or None, the small-size substitutions) of a block's leading comment lines."""
    skip, small = None, []
    for n, line in enumerate(code.splitlines()):
        if not line.strip().startswith("#"):
            break
        m = DIRECTIVE.match(line.strip())
        if not m:
            continue
        what, rest = m.groups()
        if what == "skip":
            assert n == 0, f"'# doc-test: skip (...)' must be the block's first line: {line!r}"
            assert re.fullmatch(r"\(.+\)", rest.strip()), f"a skip says why, in parentheses: {line!r}"
            skip = rest.strip()[1:-1]
        elif what == "small":
            old, sep, new = rest.partition(" -> ")
            assert sep and old, f"'# doc-test: small OLD -> NEW': {line!r}"
            small.append((old, new))
        else:
            raise AssertionError(f"unknown doc-test directive {what!r}: {line!r}")
    return skip, small


def _nethack_walk(dest: Path) -> None:
    """Two or three walking NetHack games: at least 1,032 steps (the README reads steps 1000-1032)."""
    from ldd_envs.rollouts import ingest_rollouts
    n = 2
    while True:
        ingest_rollouts("nethack", dest, n, policy="walk", max_steps=600, progress=False)
        import ldd_data
        if ldd_data.open(dest).num_steps >= 1032 or n > 6:
            return
        n += 1


FIXTURES = {"data/nethack-walk": _nethack_walk}
BLOCKS = python_blocks()


@pytest.fixture
def one_thread():
    """Tiny models on a shared machine: one torch thread (more cost ~10x in synchronisation)."""
    import torch
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def fixture_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("doc-fixtures")


def workdir(tmp_path: Path) -> Path:
    """tmp/repo with tmp/shared -> the shared folder: `../shared/...` in the docs resolves."""
    work = tmp_path / "repo"
    work.mkdir()
    if SHARED.is_dir():
        (tmp_path / "shared").symlink_to(SHARED)
    return work


def test_blocks_are_found():
    assert any(b[0].startswith("README.md:") for b in BLOCKS)
    assert len({b[0] for b in BLOCKS}) == len(BLOCKS)


@pytest.mark.parametrize("where,code", BLOCKS, ids=[b[0] for b in BLOCKS])
def test_python_block_runs(where, code, tmp_path, monkeypatch, fixture_cache, one_thread):
    skip, small = directives(code)
    if skip is not None:
        pytest.skip(f"{where}: {skip}")
    for old, new in small:
        assert old in code, f"{where}: '# doc-test: small {old} -> {new}': {old!r} is not in the block"
        code = code.replace(old, new)
    work = workdir(tmp_path)
    for name, make in FIXTURES.items():
        if name in code:
            cached = fixture_cache / name
            if not cached.exists():
                make(cached)
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            (work / name).symlink_to(cached)
    monkeypatch.chdir(work)
    compiled = compile(code, where, "exec")
    runs = 2 if "TrajectoryWriter" in code else 1  # a writing example says reruns skip: run it again
    for _ in range(runs):
        exec(compiled, {"__name__": "__doc_test__"})


def test_the_readme_writer_example_writes_once(tmp_path, monkeypatch, one_thread):
    """The README's writing example, run twice: one episode, its source skipped the second time."""
    import ldd_data
    code = next(c for w, c in BLOCKS if w.startswith("README.md:") and "TrajectoryWriter" in c)
    monkeypatch.chdir(workdir(tmp_path))
    for _ in range(2):
        exec(compile(code, "README.md", "exec"), {"__name__": "__doc_test__"})
    ds = ldd_data.open("data/mine")
    assert ds.num_episodes == 1 and ds.num_steps == 5 and len(ds.manifest["sources"]) == 1
    assert ds.episode(ds.episode_ids()[0])["caption"] == [f"step {t}" for t in range(5)]


# ------------------------------------------------------------------------------------ README "Using it"
def using_it_lines() -> list[str]:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## Using it", 1)[1].split("\n## ", 1)[0]
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", section, re.S):
        lines += [ln for ln in block.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    return lines


# one PPO rollout of 4 environments x 8 steps, one gradient step, episodes of at most 8 steps
RL_SMALL = ["--envs-per-actor", "4", "--unroll", "8", "--ppo-epochs", "1", "--ppo-minibatches", "1",
            "--eval-episodes", "4", "--eval-envs", "4", "--threads", "1", "--env-args", "max_steps=8"]
# (pattern over the line, {option: small value}, options added): the first pattern found applies
SMALL: list[tuple[str, dict[str, str], list[str]]] = [
    (r"^ldd-data record nethack", {"--episodes": "2"}, ["--max-steps", "150"]),
    (r"^ldd-data ingest ttyrec", {"--workers": "1"}, []),
    (r"^ldd-data ingest rollouts .*--split test", {"--episodes": "6"}, []),
    (r"^ldd-data ingest rollouts --env nethack", {"--episodes": "2"}, ["--max-steps", "60"]),
    (r"^ldd-data ingest rollouts", {"--episodes": "16", "--workers": "1"}, []),
    (r"^ldd-train pretrain", {"--steps": "2"},
     ["--batch-size", "2", "--seq-len", "2", "--eval-batches", "1", "--no-progress", "--threads", "1",
      "--model-args", "hidden=16", "--text-len", "8", "--episode-text-len", "16"]),
    (r"^ldd-train evaluate ", {}, ["--batches", "1", "--batch-size", "2"]),
    (r"^ldd-train rl ", {"--frames": "32"}, RL_SMALL),
    (r"^ldd-train evaluate-policy", {"--episodes": "4"}, ["--envs", "4", "--env-arg", "max_steps=8"]),
    (r"^python pipelines/expert_vs_random.py", {},
     ["--envs", "rtfm-s1-v0", "--episodes", "8", "--held-out", "4", "--steps", "2", "--batch-size", "2",
      "--eval-batches", "1", "--out", "runs/expert-vs-random"]),
]
# what a bash recipe reads from its environment, small
RECIPE_ENV = {"pipelines/rl-messenger.sh": {
    "DEMOS": "6", "PRETRAIN_STEPS": "2", "FRAMES": "32", "SEEDS": "0", "METHODS": "ldd", "EVAL_EVERY": "0",
    "EVAL_EPISODES": "4", "PRETRAIN_ARGS": "--batch-size 2 --seq-len 2 --eval-batches 1 --threads 1",
    "RL_ARGS": " ".join([*RL_SMALL, "--no-export"])}}  # its table reads eval.csv: no policy.pt2 needed


def small(argv: list[str], line: str) -> list[str]:
    for pattern, values, extra in SMALL:
        if re.search(pattern, line):
            out = list(argv)
            for opt, value in values.items():
                if opt in out:
                    out[out.index(opt) + 1] = value
            for i, a in enumerate(extra):  # options the line does not give (a flag, or one with its value)
                if a.startswith("--") and a not in out:
                    value = extra[i + 1] if i + 1 < len(extra) and not extra[i + 1].startswith("--") else None
                    out += [a] if value is None else [a, value]
            return out
    return argv


def touchdown_routes(work: Path) -> None:
    """train.json and dev.json: one short real route each (the graph's first links)."""
    from ldd_data.sources.touchdown import TouchdownGraph
    g = TouchdownGraph.load(GRAPH)
    starts = [ln.split(",")[0] for ln in (GRAPH / "links.txt").read_text().splitlines()[1:40]]
    for k, name in enumerate(("train.json", "dev.json")):
        route, cur = [starts[k * 7]], starts[k * 7]
        for _ in range(4):
            cur = min(g.neighbours(cur))
            route.append(cur)
        row = {"route_id": k, "navigation_text": "Go ahead to the corner.", "route_panoids": route,
               "start_heading": 0.0, "end_heading": 90.0, "main_pano": route[-1], "td_location_text": "there"}
        (work / name).write_text(json.dumps(row) + "\n")


def alfworld_tree(work: Path) -> None:
    d = work / "json_2.1.1" / "train"
    d.mkdir(parents=True)
    line = {"format": "ldd-alfworld-trace", "version": 1,
            "scene": "You are in a room. Your task is to: put a mug on the desk.",
            "admissible": ["look", "go to desk 1"],
            "steps": [{"command": "go to desk 1", "feedback": "You arrive at desk 1.",
                       "admissible": ["look"]}]}
    (d / "traces.jsonl").write_text(json.dumps(line) + "\n")


def test_using_it_runs_as_written(tmp_path, monkeypatch, one_thread):
    from ldd_envs.commands import main as data_main
    from ldd_train.cli import main as train_main
    lines = using_it_lines()
    assert any("data/rtfm-held-out" in ln and "ingest" in ln for ln in lines)  # evaluate's dataset is made
    work = workdir(tmp_path)
    monkeypatch.chdir(work)
    monkeypatch.setenv("LDD_DATA_ROOT", str(work / "data"))  # registry names: the data/ these lines write
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "OMP_NUM_THREADS": "1", "RUNS": str(work / "runs")}
    done = []
    for line in lines:
        argv = shlex.split(line, comments=True)
        if "touchdown" in argv and "ingest" in argv:
            if not (GRAPH / "links.txt").is_file():
                continue  # no Touchdown graph on this machine (tests/test_cli_sources.py skips too)
            touchdown_routes(work)
        if "alfworld" in argv and "ingest" in argv:
            alfworld_tree(work)
        argv = small(argv, line)
        t0 = time.monotonic()
        if argv[0] in ("ldd-data", "ldd-train"):
            r = CliRunner().invoke(data_main if argv[0] == "ldd-data" else train_main, argv[1:])
            assert r.exit_code == 0, f"{line}\n{' '.join(argv)}\n{r.output}\n{r.exception!r}"
        elif argv[0] == "python" and argv[1].endswith(".py"):
            monkeypatch.setattr(sys, "argv", [str(REPO / argv[1]), *argv[2:]])
            runpy.run_path(str(REPO / argv[1]), run_name="__main__")
        elif argv[0] == "bash":
            r = subprocess.run(["bash", str(REPO / argv[1]), *argv[2:]], cwd=work, capture_output=True,
                               text=True, env={**env, **RECIPE_ENV.get(argv[1], {})})
            assert r.returncode == 0, f"{line}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
        else:
            raise AssertionError(f"README 'Using it': {line!r}: the smoke test does not know how to run it")
        done.append(argv[0])
        print(f"{time.monotonic() - t0:6.1f} s  {' '.join(argv)}")  # pytest -s shows what each line costs
    assert len(done) >= len(lines) - 1
    import ldd_data
    assert ldd_data.open("data/rtfm-held-out").episodes["split"].to_pylist() == ["test"] * 6
    assert (work / "runs" / "rl-ldd" / "policy.pt2").is_file()
    made = [d for d in (work / "data").iterdir() if (d / "manifest.json").is_file()]
    assert len(made) >= 7 and not [d for d in made if (d / "_staging").exists()]  # no empty _staging/ left
