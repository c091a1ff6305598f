"""The file helpers: the readable JSON a manifest is written as."""
import json

from ldd_data.format.files import readable_json


def test_readable_json_round_trips_with_one_line_per_entry_of_the_first_two_levels():
    files = {"shards/000000/steps.parquet": {"sha256": "ab", "bytes": 3},
             "shards/000000/stats.json": {"sha256": "cd", "bytes": 4}}
    obj = {"format": "ldd-trajectories", "files": files,
           "shards": [{"id": 0, "steps": 5}, {"id": 1, "steps": 6}], "empty": {}, "none": [], "n": 1.5,
           "name": "é \n \"quoted\""}
    text = readable_json(obj)
    assert json.loads(text) == obj
    lines = text.splitlines()
    assert lines[0] == "{" and lines[-1] == "}"
    assert '  "shards/000000/steps.parquet": {"sha256": "ab", "bytes": 3},' in lines
    assert '  {"id": 1, "steps": 6}' in lines and ' "empty": {},' in lines and ' "none": [],' in lines
    assert len(lines) == 2 + 1 + 4 + 4 + 4  # braces, format, files and shards (2 entries each), the rest
    for other in ([], {}, [1, {"a": [2]}], "x", None, 3):
        assert json.loads(readable_json(other)) == other


def test_readable_json_writes_keys_that_are_not_strings_as_json_does():
    obj = {"a": {1: 2, 2.5: True, None: 3}, 7: "x"}
    assert json.loads(readable_json(obj)) == json.loads(json.dumps(obj))
