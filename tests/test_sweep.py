"""The Dask sweep: a tiny grid on a 2-worker LocalCluster, resume, failed runs recorded."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import cloudpickle
import pytest

from tools.experiment import main as experiment_main
from tools.experiments.sweep import (
    GridError,
    execute,
    load_grid,
    read_results,
    robustness_map,
    run_sweep,
)

REPO = Path(__file__).resolve().parents[1]
CI_GRID = REPO / "config" / "sweeps" / "ci.toml"

# The tasks below must reach the worker processes by value: this module is not importable
# there under the name pytest gave it.
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _tiny(tmp_path: Path, duration: float = 1.5):
    grid = load_grid(CI_GRID, quick=True)
    runs = tuple(replace(s, duration=duration) for s in grid.runs)
    return replace(grid, runs=runs)


def test_tiny_grid_on_two_workers_then_resume(tmp_path):
    grid = _tiny(tmp_path)
    assert len(grid.runs) == 4
    assert len({s.run_id for s in grid.runs}) == 4
    summary = run_sweep(grid, tmp_path / "s", workers=2, progress=False)
    assert (summary.done, summary.failed, summary.workers) == (4, 0, 2)
    rows = read_results(summary.table)
    assert sorted(r["run_id"] for r in rows) == sorted(s.run_id for s in grid.runs)
    assert {r["status"] for r in rows} == {"ok"}
    assert {r["controller"] for r in rows} == {"pitkanen", "pure_pursuit"}
    for r in rows:
        assert r["end_reason"].startswith("duration")
        assert float(r["sim_s"]) == pytest.approx(1.5, abs=0.02)
        assert 0.0 < float(r["worst_rms_cte"]) < 0.2
        assert r["lap1_rms_cte"] == r["worst_rms_cte"]  # one (partial) lap
    # A run on a worker gives what the same run gives here (lockstep: a pure function).
    spec = grid.runs[0]
    here = execute(spec)
    there = next(r for r in rows if r["run_id"] == spec.run_id)
    assert repr(here["worst_rms_cte"]) == there["worst_rms_cte"]
    # Resume: nothing left to do, the table is unchanged.
    before = summary.table.read_text()
    again = run_sweep(grid, tmp_path / "s", workers=1, resume=True, progress=False)
    assert (again.skipped, again.done, again.failed) == (4, 0, 0)
    assert summary.table.read_text() == before
    png = robustness_map(rows, tmp_path / "map.png")
    assert png is not None and png.stat().st_size > 10_000


def _flaky_task(attempts: Path, raising: str = "", dying: str = ""):
    def task(spec, keep):
        import os

        with Path(attempts).open("a") as f:
            f.write(spec.run_id + "\n")
        if spec.run_id == raising:
            raise RuntimeError(f"boom in run {spec.run_id}")
        if spec.run_id == dying:
            os._exit(3)
        return {"run_id": spec.run_id, "status": "ok", "controller": spec.controller}

    return task


def _two_runs_one_failing(tmp_path, how: str):
    """A two-run sweep whose first run fails ``how`` ("raising" or "dying") every time:
    the summary, the two run ids and the run id of every attempt."""
    grid = _tiny(tmp_path)
    grid = replace(grid, runs=grid.runs[:2])
    ids = tuple(s.run_id for s in grid.runs)
    attempts = tmp_path / "attempts.txt"
    task = _flaky_task(attempts, **{how: ids[0]})
    summary = run_sweep(grid, tmp_path / "s", workers=1, task=task, progress=False)
    return summary, ids, attempts.read_text().split()


def test_a_raising_run_is_retried_once_then_recorded_failed(tmp_path):
    summary, (raising, fine), tries = _two_runs_one_failing(tmp_path, "raising")
    assert (summary.done, summary.failed) == (1, 1)
    assert (tries.count(raising), tries.count(fine)) == (2, 1)  # the first try, one retry
    rows = {r["run_id"]: r for r in read_results(summary.table)}
    assert len(rows) == 2
    assert rows[raising]["status"] == "failed" and "boom in run" in rows[raising]["error"]
    assert rows[fine]["status"] == "ok"


def test_a_run_whose_worker_dies_is_retried_once_then_recorded_failed(tmp_path):
    """The worker process exits mid-run (a segfaulting plant, an OOM kill): the run goes
    to the restarted worker once more, then it is a failed row; the other run finishes
    (Dask may recompute a finished run whose result died with the worker: one row)."""
    summary, (dying, fine), tries = _two_runs_one_failing(tmp_path, "dying")
    assert (summary.done, summary.failed) == (1, 1)
    assert tries.count(dying) == 2
    rows = read_results(summary.table)
    assert sorted(r["run_id"] for r in rows) == sorted([dying, fine])
    by_id = {r["run_id"]: r for r in rows}
    assert by_id[dying]["status"] == "failed" and "KilledWorker" in by_id[dying]["error"]
    assert by_id[fine]["status"] == "ok"


def test_a_table_exists_without_resume_and_bad_grids_name_the_key(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "results.csv").write_text("run_id\n")
    with pytest.raises(GridError, match="--resume"):
        run_sweep(_tiny(tmp_path), tmp_path / "s", workers=1, progress=False)
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\ninertia_factr = [1.0]\n")
    with pytest.raises(GridError, match="grid.inertia_factr"):
        load_grid(bad)
    bad.write_text("[grid]\ncontroller = ['lqr']\n")
    assert experiment_main(["sweep", "--grid", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "lqr" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["ci", "robustness", "floor_and_load"])
def test_the_example_grids_load(name):
    grid = load_grid(REPO / "config" / "sweeps" / f"{name}.toml")
    quick = load_grid(REPO / "config" / "sweeps" / f"{name}.toml", quick=True)
    assert len(grid.runs) == len(quick.runs) == len({s.run_id for s in grid.runs})
    assert all(s.duration > 0 for s in quick.runs)
    if name == "robustness":
        assert len(grid.runs) >= 100
