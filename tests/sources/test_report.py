"""The ingest report every ingest command writes: counts, the JSON on disk, the printed line."""
import json

from ldd_data.sources.report import REPORT, IngestReport


def test_counts_json_and_line(tmp_path):
    r = IngestReport({"files": 2, "routes": 3}, "steps",
                     [{"source": "a", "status": "ok", "steps": 5},
                      {"source": "b", "status": "skipped", "steps": 0},
                      {"source": "c", "status": "failed", "steps": 0, "error": "c: bad"}],
                     seconds=2.0, details={"graph": {"links": 7}})
    assert r.write(tmp_path) is r
    on_disk = json.loads((tmp_path / REPORT).read_text())
    history = on_disk.pop("history")
    assert history == [] and on_disk == r.to_dict() and r["summary"] == on_disk["summary"]  # a first run
    assert list(on_disk["summary"]) == ["files", "routes", "ok", "skipped", "failed", "ignored", "warnings",
                                        "steps", "seconds", "graph"]
    assert [on_disk["summary"][k] for k in ("ok", "skipped", "failed", "steps")] == [1, 1, 1, 5]
    assert r.failures() == ["c: bad"] and r.any_failed
    assert r.headline("ds") == ("ds: 2 files, 3 routes: 1 ingested, 1 already in, 1 failed; 5 steps in 2.0 s "
                                f"(2 steps/s); report: ds/{REPORT}")


def test_a_problem_fails_the_run_and_shown_details_print():
    r = IngestReport({"episodes": 2}, "steps", [{"source": "x", "status": "ok", "steps": 3}],
                     details={"win_rate": 0.5, "workers": 1}, shown=("win_rate",))
    assert not r.any_failed and r.seconds == 0.0
    assert "3 steps in 0.0 s (0 steps/s), win rate 0.500; report:" in r.headline("out")
    r.problems.append("worker 12 exited with code 1")
    assert r.any_failed
    assert IngestReport({"games": 0}, "frames").headline("o").startswith("o: 0 games: 0 ingested")
