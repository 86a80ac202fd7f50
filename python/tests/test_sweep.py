import csv
import io
import json
from pathlib import Path

import pytest

import endotwin
from endotwin.sweep import run_local

# A tiny sweep: task 1, one trial, both methods (2 trials), a shortened goal.
TINY = dict(tasks=[1], trials=1, methods=["planning", "no-planning"], seed=3, goal_advance_m=0.003, time_limit_s=2.0)
WALL_CLOCK = {"wall_time_s", "real_time_factor"}


def _csv_without_wall_clock(text):
    rows = list(csv.DictReader(io.StringIO(text)))
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]


def _json_without_wall_clock(v):
    if isinstance(v, dict):
        return {k: _json_without_wall_clock(x) for k, x in v.items() if k not in WALL_CLOCK | {"jobs"}}
    if isinstance(v, list):
        return [_json_without_wall_clock(x) for x in v]
    return v


def test_sweep_on_ray_matches_a_local_run_resumes_and_survives_a_dead_worker(ray_local, tmp_path):
    local, remote = tmp_path / "local", tmp_path / "ray"
    run_local(local, jobs=1, **TINY)
    crash = tmp_path / "crashed-once"
    res = endotwin.sweep(remote, _crash_marker=str(crash), **TINY)
    assert crash.exists(), "a worker died during the sweep"
    assert sorted(res["ran"]) == ["task1-planning-0", "task1-visual-mpc-0"] and res["skipped"] == []
    # The same outputs as the local run, byte for byte, apart from the wall-clock fields.
    a, b = (local / "results.csv").read_text(), (remote / "results.csv").read_text()
    assert a.splitlines()[0] == b.splitlines()[0]
    assert _csv_without_wall_clock(a) == _csv_without_wall_clock(b)
    ja, jb = (json.loads((d / "results.json").read_text()) for d in (local, remote))
    assert _json_without_wall_clock(ja) == _json_without_wall_clock(jb)
    for label in res["ran"]:
        ta = (local / "trials" / label / "trace.csv").read_bytes()
        tb = (remote / "trials" / label / "trace.csv").read_bytes()
        assert ta == tb and len(ta.splitlines()) > 5
    assert (local / "fig7.png").read_bytes() == (remote / "fig7.png").read_bytes()
    tables = [(d / "table.md").read_text().splitlines() for d in (local, remote)]
    assert [l for l in tables[0] if "wall time" not in l] == [l for l in tables[1] if "wall time" not in l]

    # Resume: nothing left to run; then only the trial whose result is gone.
    again = endotwin.sweep(remote, **TINY)
    assert again["ran"] == [] and len(again["skipped"]) == 2
    assert _csv_without_wall_clock(again["results_csv"]) == _csv_without_wall_clock(a)
    (remote / "trials" / "task1-planning-0" / "result.toml").unlink()
    third = endotwin.sweep(remote, **TINY)
    assert third["ran"] == ["task1-planning-0"] and third["skipped"] == ["task1-visual-mpc-0"]
    assert _csv_without_wall_clock((remote / "results.csv").read_text()) == _csv_without_wall_clock(a)


def test_a_sweep_of_anatomies_and_scenario_files_matches_a_local_run(ray_local, tmp_path):
    # The benchmark's cases on Ray: a randomised anatomy on the living colon (generated on the
    # worker from the seed) and a scenario file of the user's own (a copy of Task 1's).
    pipe = tmp_path / "my-pipe.toml"
    pipe.write_text((Path(__file__).resolve().parents[2] / "scenarios" / "task1.toml").read_text())
    kw = dict(tasks=[], trials=1, methods=["planning"], seed=3, goal_advance_m=0.003, time_limit_s=2.0,
              anatomies=1, anatomy_tissue="compliant", scenario_files=[pipe])
    local, remote = tmp_path / "local", tmp_path / "ray"
    run_local(local, jobs=1, **kw)
    res = endotwin.sweep(remote, **kw)
    assert sorted(res["ran"]) == ["anatomy00-planning-0", "my-pipe-planning-0"]
    a, b = (local / "results.csv").read_text(), (remote / "results.csv").read_text()
    assert _csv_without_wall_clock(a) == _csv_without_wall_clock(b)
    rows = {r["case"]: r for r in csv.DictReader(io.StringIO(a))}
    assert set(rows) == {"anatomy00", "my-pipe"} and rows["my-pipe"]["task"] == ""
    ja = json.loads((local / "results.json").read_text())
    assert [t["tissue_model"] for t in ja["trials"] if t["case"] == "anatomy00"] == ["compliant"]


def test_bad_sweep_options_are_errors(tmp_path):
    with pytest.raises(ValueError, match="task 7"):
        endotwin._endotwin.plan_trials(str(tmp_path), tasks=[7], trials=1, methods=["planning"], seed=1)
    with pytest.raises(ValueError, match="methods"):
        endotwin._endotwin.plan_trials(str(tmp_path), tasks=[1], trials=1, methods=["fastest"], seed=1)
    with pytest.raises(ValueError, match="not finished"):
        endotwin._endotwin.gather(str(tmp_path), tasks=[1], trials=1, methods=["planning"], seed=1, wall_time_s=0.0)
    with pytest.raises(ValueError, match="anatomy_tissue"):
        endotwin._endotwin.plan_trials(str(tmp_path), tasks=[], trials=1, methods=["planning"], seed=1,
                                       anatomies=1, anatomy_tissue="jelly")
    with pytest.raises(ValueError, match="no-such.toml"):
        endotwin._endotwin.plan_trials(str(tmp_path), tasks=[], trials=1, methods=["planning"], seed=1,
                                       scenario_files=[str(tmp_path / "no-such.toml")])
