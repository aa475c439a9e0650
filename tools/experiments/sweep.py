"""Parameter sweeps of lockstep runs on dask.distributed (``diffbot-experiment sweep``).

A grid file (TOML, examples in config/sweeps/) names the parameters of :class:`RunSpec`
and the values each takes; every combination is one run, and every run is one Dask task
executed in a worker process (the daemon against the PyBullet plant in lockstep over an
in-process virtual bus, :func:`tools.experiments.scenarios.run_scenario`). Lockstep runs
are pure functions of their parameters (DESIGN.md "Lockstep contract"), so where a task
runs does not change its result.

    [sweep]
    laps = 2                   # laps per run
    duration = 0.0             # s of simulated time per run (0: the scenario time limit)
    seed = 0                   # the plant's fault seed (recorded per row)

    [sweep.quick]              # what --quick changes (CI-sized runs)
    laps = 1
    duration = 6.0

    [grid]                     # a list is swept, a scalar is fixed
    inertia_factor = [0.25, 1.0, 4.0]   # estimate = factor x (m, I_o) of Table I, true COM
    stall_force = [150.0, 300.0]        # N, the true motors and the daemon's torque model
    mu = 2.5                            # tyre Coulomb coefficient (sim RobotParams)
    com_height = 0.5                    # m, height of the payload's centre (the COM's)
    payload_shift = [[0.0, 0.0]]        # m, (dx, dy) of the payload from t = 0
    controller = ["pitkanen", "pure_pursuit"]
    path = "figure_eight"               # config/paths/<name>.json
    speed = [1.0, 0.5]                  # v_B,cl = base + amplitude cos t [m/s]

Results go to ``DIR/results.csv``, one row per run, appended as runs finish (see
:data:`BASE_COLUMNS`; per-lap columns ``lapK_time``, ``lapK_rms_cte``, ``lapK_max_cte``,
``lapK_saturation``, ``lapK_min_predicted_load``). A task that raises is retried once (Dask
``retries=1``); a worker
that dies takes its task to another worker once (``distributed.scheduler.allowed-failures
= 1`` and ``worker-saturation = 1.0`` on a cluster this module starts; start a remote
scheduler with the same settings, see README); after that the run is recorded with status
``failed`` and the error. ``--resume`` skips every run whose id is already in the table.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import shutil
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from diffbot_hw.status_line import StatusLine, bar
from tools.experiments.scenarios import ROOT, Scenario

PATHS = ROOT / "config" / "paths"

#: Columns of every row before the per-lap ones.
BASE_COLUMNS = (
    "run_id",
    "status",  # ok | failed
    "inertia_factor",
    "stall_force",
    "mu",
    "com_height",
    "payload_dx",
    "payload_dy",
    "controller",
    "path",
    "speed_base",
    "speed_amplitude",
    "laps",
    "duration",
    "seed",
    "end_reason",
    "exit_code",
    "laps_completed",
    "worst_rms_cte",
    "mean_rms_cte",
    "worst_max_cte",
    "rms_cte",
    "tipped_over",
    "wall_s",
    "sim_s",
    "plan_lap_time",  # the speed planner's lap-time bound [s]; empty without a planner
    "worker",
    "error",
)
LAP_FIELDS = ("time", "rms_cte", "max_cte", "saturation", "min_predicted_load")


class GridError(ValueError):
    """A grid file that cannot be used (the message names the key)."""


@dataclass(frozen=True)
class RunSpec:
    """One run's parameters (units as in the module docstring)."""

    inertia_factor: float = 1.0
    stall_force: float = 300.0
    mu: float = 2.5
    com_height: float = 0.5
    payload_dx: float = 0.0
    payload_dy: float = 0.0
    controller: str = "pitkanen"
    path: str = "figure_eight"
    speed_base: float = 1.0
    speed_amplitude: float = 0.5
    laps: int = 1
    duration: float = 0.0
    seed: int = 0

    @property
    def run_id(self) -> str:
        """Stable id of the parameters (the key --resume matches on)."""
        text = json.dumps(asdict(self), sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:12]

    def params(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Grid:
    """A parsed grid file: the runs and the sweep settings."""

    runs: tuple[RunSpec, ...]
    laps: int
    source: str

    @property
    def columns(self) -> tuple[str, ...]:
        per_lap = tuple(f"lap{k}_{f}" for k in range(1, self.laps + 1) for f in LAP_FIELDS)
        return BASE_COLUMNS + per_lap


_GRID_KEYS = {
    "inertia_factor", "stall_force", "mu", "com_height", "payload_shift", "controller",
    "path", "speed",
}  # fmt: skip
_SWEEP_KEYS = {"laps", "duration", "seed", "quick", "name", "description"}
_CONTROLLERS = ("pitkanen", "pure_pursuit")


def load_grid(path: str | Path, quick: bool = False) -> Grid:
    """Read a grid file; raises :class:`GridError` naming a bad key."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise GridError(f"{path}: {exc}") from exc
    for key in doc:
        if key not in ("sweep", "grid"):
            raise GridError(f"{path}: unknown section [{key}]")
    sweep = dict(doc.get("sweep", {}))
    for key in sweep:
        if key not in _SWEEP_KEYS:
            raise GridError(f"{path}: unknown key sweep.{key}")
    quick_over = sweep.pop("quick", {})
    for key in quick_over:
        if key not in ("laps", "duration"):
            raise GridError(f"{path}: unknown key sweep.quick.{key}")
    if quick:
        sweep.update(quick_over)
    laps = _int(sweep.get("laps", 1), "sweep.laps", path)
    if laps < 1:
        raise GridError(f"{path}: sweep.laps must be >= 1")
    duration = _num(sweep.get("duration", 0.0), "sweep.duration", path)
    seed = _int(sweep.get("seed", 0), "sweep.seed", path)
    grid = doc.get("grid", {})
    axes: dict[str, list] = {}
    for key, value in grid.items():
        if key not in _GRID_KEYS:
            raise GridError(f"{path}: unknown key grid.{key}")
        pairs = key in ("payload_shift", "speed")
        if pairs:
            values = value if value and isinstance(value[0], list) else [value]
            for v in values:
                if len(v) != 2:
                    raise GridError(f"{path}: grid.{key} wants [a, b] pairs, got {v!r}")
        else:
            values = value if isinstance(value, list) else [value]
        if not values:
            raise GridError(f"{path}: grid.{key} is empty")
        axes[key] = values
    for c in axes.get("controller", []):
        if c not in _CONTROLLERS:
            raise GridError(f"{path}: grid.controller {c!r} not one of {_CONTROLLERS}")
    for p in axes.get("path", []):
        if not (PATHS / f"{p}.json").is_file():
            raise GridError(f"{path}: grid.path {p!r}: no {PATHS / (p + '.json')}")
    runs = []
    keys = list(axes)
    for combo in itertools.product(*(axes[k] for k in keys)):
        kw: dict[str, Any] = {"laps": laps, "duration": duration, "seed": seed}
        for key, value in zip(keys, combo, strict=True):
            if key == "payload_shift":
                kw["payload_dx"], kw["payload_dy"] = (float(value[0]), float(value[1]))
            elif key == "speed":
                kw["speed_base"], kw["speed_amplitude"] = (float(value[0]), float(value[1]))
            elif key in ("controller", "path"):
                kw[key] = str(value)
            else:
                kw[key] = _num(value, f"grid.{key}", path)
        runs.append(RunSpec(**kw))
    return Grid(tuple(runs), laps, str(path))


def _num(value: Any, key: str, path: Path) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise GridError(f"{path}: {key} must be a finite number, got {value!r}")
    return float(value)


def _int(value: Any, key: str, path: Path) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise GridError(f"{path}: {key} must be an integer, got {value!r}")
    return value


# ---- one run (in a worker process) -------------------------------------------------------


def plant_and_overrides(spec: RunSpec) -> tuple[Scenario, Any, dict[str, Any]]:
    """The scenario, plant config and daemon-config overrides of a run."""
    from controller.spatial import TABLE_I_INERTIA, Inertia
    from diffbot_hw.pathfile import load_path
    from sim.faults import FaultConfig, PayloadShift
    from tools.experiments.scenarios import sim_config

    k = spec.inertia_factor
    real = TABLE_I_INERTIA
    estimate = Inertia(m=k * real.m, I_o=k * real.I_o, x_o=real.x_o, y_o=real.y_o)
    sc = Scenario(
        name=f"sweep-{spec.run_id}",
        title="sweep run",
        setup="A",
        kind=spec.controller,
        estimate=estimate,
        speed=(spec.speed_base, spec.speed_amplitude),
    )
    path_file = PATHS / f"{spec.path}.json"
    start = load_path(path_file).at(0.0)
    base = sim_config(sc)
    motor = {"stall_force": spec.stall_force, "no_load_speed": 5.0}
    shift = ()
    if spec.payload_dx or spec.payload_dy:
        shift = (PayloadShift(at=0.0, dx=spec.payload_dx, dy=spec.payload_dy),)
    plant = replace(
        base,
        robot=replace(base.robot, wheel_friction=spec.mu, payload_z=spec.com_height),
        left=replace(base.left, **motor),
        right=replace(base.right, **motor),
        faults=FaultConfig(payload_shift=shift, seed=spec.seed),
        start=(start.x, start.y, start.alpha),
    )
    axis = {"stall_force": spec.stall_force}
    overrides = {
        "axes": {"left": axis, "right": axis},
        "path": {"file": str(path_file)},
        "pose": {"x": start.x, "y": start.y, "heading": start.alpha},
    }
    return sc, plant, overrides


def execute(spec: RunSpec, keep: str | None = None) -> dict[str, Any]:
    """Run one spec and return its table row (status ok). Raises if the run crashed.

    keep: a directory to leave the run's telemetry and config in (DIR/runs/ID); by
    default they go to a temporary directory that is removed."""
    import socket

    from diffbot_hw.pathfile import load_path
    from tools.experiments.metrics import lap_metrics, overall, read_telemetry
    from tools.experiments.scenarios import run_scenario

    sc, plant, overrides = plant_and_overrides(spec)
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="diffbot-sweep-"))
    try:
        out = run_scenario(
            sc, work, laps=spec.laps, duration=spec.duration, plant=plant, overrides=overrides
        )
        tel = read_telemetry(out.csv) if out.csv.exists() else None
        row: dict[str, Any] = {
            **_param_cells(spec),
            "status": "ok",
            "end_reason": out.reason,
            "exit_code": out.exit_code,
            "tipped_over": int(out.tipped),
            "wall_s": round(out.wall, 3),
            "worker": socket.gethostname(),
            "error": "",
        }
        if tel is None or not tel["t"].size:
            row.update(laps_completed=0, sim_s=0.0)
            return row
        finished = out.reason.startswith("finished")
        path = load_path(PATHS / f"{spec.path}.json")
        per_lap, cte, head = lap_metrics(tel, path, finished, spec.laps, out.plan_lap_time)
        allm = overall(tel, cte, head)
        complete = [lap for lap in per_lap if lap["complete"]]
        rms = [lap["rms_cte"] for lap in per_lap]
        row.update(
            laps_completed=len(complete),
            worst_rms_cte=max(rms) if rms else math.nan,
            mean_rms_cte=sum(rms) / len(rms) if rms else math.nan,
            worst_max_cte=max(lap["max_cte"] for lap in per_lap) if per_lap else math.nan,
            rms_cte=allm["rms_cte"],
            sim_s=float(tel["t"][-1]),
            plan_lap_time=out.plan_lap_time,
        )
        for lap in per_lap:
            k = lap["lap"]
            if k > spec.laps:
                continue
            row[f"lap{k}_time"] = lap["lap_time"] if lap["complete"] else math.nan
            row[f"lap{k}_rms_cte"] = lap["rms_cte"]
            row[f"lap{k}_max_cte"] = lap["max_cte"]
            row[f"lap{k}_saturation"] = lap["saturation"]
            row[f"lap{k}_min_predicted_load"] = lap["min_predicted_load"]
        return row
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)


def _param_cells(spec: RunSpec) -> dict[str, Any]:
    return {"run_id": spec.run_id, **spec.params()}


def failed_row(spec: RunSpec, error: BaseException | str) -> dict[str, Any]:
    text = error if isinstance(error, str) else f"{type(error).__name__}: {error}"
    return {**_param_cells(spec), "status": "failed", "error": text.replace("\n", " ")[:500]}


# ---- the table -----------------------------------------------------------------------------


class ResultTable:
    """DIR/results.csv, appended one row at a time and flushed (nothing lost on a crash)."""

    def __init__(self, file: Path, columns: Sequence[str]) -> None:
        self.file = file
        self.columns = list(columns)
        existing = self.file.exists() and self.file.stat().st_size > 0
        if existing:
            with self.file.open(newline="") as f:
                header = next(csv.reader(f), [])
            if header != self.columns:
                raise GridError(
                    f"{self.file}: its columns are not this grid's (another grid or laps?); "
                    "use another --out"
                )
        self._fh = self.file.open("a", newline="")
        self._w = csv.DictWriter(self._fh, self.columns, restval="", extrasaction="ignore")
        if not existing:
            self._w.writeheader()
            self._fh.flush()

    def done_ids(self) -> set[str]:
        with self.file.open(newline="") as f:
            return {r["run_id"] for r in csv.DictReader(f)}

    def append(self, row: dict[str, Any]) -> None:
        self._w.writerow({k: _cell(v) for k, v in row.items()})
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def _cell(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    return v


def read_results(file: Path) -> list[dict[str, str]]:
    with Path(file).open(newline="") as f:
        return list(csv.DictReader(f))


# ---- the sweep (client side) -----------------------------------------------------------------


@dataclass
class SweepSummary:
    total: int
    skipped: int
    done: int
    failed: int
    wall: float
    workers: int
    table: Path
    task_wall: float = 0.0  # s from the first submission to the last result (no start-up)


class Progress:
    """One line on stderr: a bar, done / failed / remaining and the ETA."""

    def __init__(self, total: int, stream=sys.stderr) -> None:
        self.total = total
        self.status = StatusLine(stream)
        self.t0 = time.perf_counter()

    def line(self, done: int, failed: int) -> str:
        finished = done + failed
        remaining = self.total - finished
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / finished * remaining if finished else math.nan
        frac = finished / self.total if self.total else 1.0
        eta_s = "--" if math.isnan(eta) else _hms(eta)
        return (
            f"{bar(frac)} {done} done, {failed} failed, {remaining} remaining; "
            f"elapsed {_hms(elapsed)}, ETA {eta_s}"
        )

    def update(self, done: int, failed: int) -> None:
        self.status.write(self.line(done, failed))

    def close(self) -> None:
        self.status.close()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


def local_cluster(workers: int | None):
    """A LocalCluster on 127.0.0.1: one single-threaded worker process per core (or
    `workers`), no dashboard, a dead worker's task retried once."""
    import logging
    import os

    import dask
    from dask.distributed import LocalCluster

    logging.getLogger("distributed").setLevel(logging.WARNING)
    n = workers or os.cpu_count() or 1
    # worker-saturation 1: a worker holds only the task it runs, so a worker that dies
    # takes only that run with it (queued tasks would count a failure each too).
    settings = {
        "distributed.scheduler.allowed-failures": 1,
        "distributed.scheduler.worker-saturation": 1.0,
    }
    with dask.config.set(settings):
        return LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            scheduler_port=0,
            dashboard_address=None,
            silence_logs=40,
        )


def run_sweep(
    grid: Grid,
    out: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    keep_runs: bool = False,
    task: Callable[..., dict[str, Any]] = execute,
    progress: bool = True,
    stream=sys.stderr,
) -> SweepSummary:
    """Run every spec of `grid` not yet in DIR/results.csv (with `resume`) as Dask tasks;
    rows are appended as runs finish. `task(spec, keep)` is the run (tests swap it)."""
    from dask.distributed import Client, as_completed

    out.mkdir(parents=True, exist_ok=True)
    file = out / "results.csv"
    if file.exists() and not resume:
        raise GridError(f"{file} exists: pass --resume to continue it, or another --out")
    table = ResultTable(file, grid.columns)
    done_ids = table.done_ids() if resume else set()
    todo = [s for s in grid.runs if s.run_id not in done_ids]
    skipped = len(grid.runs) - len(todo)
    if not todo:
        table.close()
        print(f"sweep {grid.source}: all {skipped} runs already in {file}", file=stream)
        return SweepSummary(len(grid.runs), skipped, 0, 0, 0.0, 0, file)
    cluster = None
    t0 = time.perf_counter()
    done = failed = 0
    try:
        if scheduler:
            client = Client(scheduler, timeout=30)
        else:
            cluster = local_cluster(workers)
            client = Client(cluster)
        n_workers = len(client.scheduler_info()["workers"])
        print(
            f"sweep {grid.source}: {len(grid.runs)} runs, {skipped} already in {file}, "
            f"{len(todo)} to do on {n_workers} worker(s) at {client.scheduler.address}",
            file=stream,
        )
        bar = Progress(len(todo), stream) if progress else None
        runs_dir = out / "runs"
        futures = {}
        t_submit = time.perf_counter()
        for spec in todo:
            keep = str(runs_dir / spec.run_id) if keep_runs else None
            fut = client.submit(task, spec, keep, key=f"run-{spec.run_id}", retries=1, pure=False)
            futures[fut] = spec
        for fut in as_completed(futures):
            spec = futures[fut]
            try:
                row = fut.result()
                done += 1
            except Exception as exc:  # noqa: BLE001 - a failed run is a row, not a crash
                row = failed_row(spec, exc)
                failed += 1
            table.append(row)
            fut.release()
            if bar is not None:
                bar.update(done, failed)
        task_wall = time.perf_counter() - t_submit
        if bar is not None:
            bar.close()
        client.close()
    finally:
        table.close()
        if cluster is not None:
            cluster.close()
    return SweepSummary(
        len(grid.runs), skipped, done, failed, time.perf_counter() - t0,
        n_workers, file, task_wall,
    )  # fmt: skip


# ---- figures ---------------------------------------------------------------------------------


def robustness_map(
    results: Iterable[dict[str, str]],
    file: Path,
    x: str = "inertia_factor",
    y: str = "stall_force",
    metric: str = "worst_rms_cte",
    where: dict[str, float] | None = None,
) -> Path | None:
    """Heat maps of `metric` over `x` × `y`, one panel per controller side by side (the
    paper's controller beside the baseline). Where several runs share a cell (other
    parameters swept too) the worst value is shown; a cell with a failed run, or a run
    that did not complete its laps, is marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [
        r for r in results
        if all(float(r[k]) == float(v) for k, v in (where or {}).items())
    ]  # fmt: skip
    if not rows:
        return None
    xs = sorted({float(r[x]) for r in rows})
    ys = sorted({float(r[y]) for r in rows})
    kinds = [k for k in _CONTROLLERS if any(r["controller"] == k for r in rows)]
    values = {k: np.full((len(ys), len(xs)), np.nan) for k in kinds}
    marks: dict[str, dict[tuple[int, int], str]] = {k: {} for k in kinds}
    for r in rows:
        k = r["controller"]
        i, j = ys.index(float(r[y])), xs.index(float(r[x]))
        if r["status"] != "ok":
            marks[k][(i, j)] = "failed"
            continue
        v = float(r[metric]) if r.get(metric) not in (None, "") else math.nan
        if math.isfinite(v):
            cur = values[k][i, j]
            values[k][i, j] = v if math.isnan(cur) else max(cur, v)
        if int(r.get("laps_completed") or 0) < int(r["laps"]):
            marks[k].setdefault((i, j), "not done")
    finite = [v for a in values.values() for v in a.ravel() if math.isfinite(v)]
    vmax = max(finite) if finite else 1.0
    fig, axes = plt.subplots(
        1, len(kinds), figsize=(4.2 * len(kinds) + 1, 3.6), squeeze=False, sharey=True
    )
    label = {"pitkanen": "Pitkänen (paper)", "pure_pursuit": "pure pursuit + PI (baseline)"}
    im = None
    for ax, k in zip(axes[0], kinds, strict=True):
        im = ax.imshow(values[k], origin="lower", cmap="viridis", vmin=0.0, vmax=vmax,
                       aspect="auto")  # fmt: skip
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        ax.set_xlabel(x)
        ax.set_title(label.get(k, k), fontsize=10)
        for i in range(len(ys)):
            for j in range(len(xs)):
                v = values[k][i, j]
                note = marks[k].get((i, j))
                text = "" if math.isnan(v) else f"{v:.2f}"
                if note:
                    text += ("\n" if text else "") + ("FAILED" if note == "failed" else "×")
                ax.text(j, i, text, ha="center", va="center", fontsize=7,
                        color="w" if math.isnan(v) or v < 0.6 * vmax else "k")  # fmt: skip
    axes[0][0].set_ylabel(y)
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), label=f"{metric} [m]")
    held = ", ".join(f"{k} = {v:g}" for k, v in (where or {}).items())
    fig.suptitle(
        f"{metric}{' at ' + held if held else ''} (worst over the other parameters; "
        "× = laps not completed)",
        fontsize=9,
    )
    file.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(file, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return file


def summary_markdown(rows: list[dict[str, str]], by: str = "mu") -> list[str]:
    """A results-page table of a sweep: per controller and value of `by`, how many runs
    completed their laps, and the median and worst of their worst-lap RMS error."""
    import statistics

    out = [
        f"| controller | {by} | runs | laps completed | failed | median worst-lap RMS [m] "
        "| worst [m] | wall s per run (median) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(r["controller"], float(r[by])) for r in rows})
    for kind, value in keys:
        group = [r for r in rows if r["controller"] == kind and float(r[by]) == value]
        ok = [r for r in group if r["status"] == "ok"]
        done = [r for r in ok if int(r["laps_completed"] or 0) >= int(r["laps"])]
        rms = [float(r["worst_rms_cte"]) for r in ok if r["worst_rms_cte"] not in ("", None)]
        walls = [float(r["wall_s"]) for r in ok if r["wall_s"]]
        med = f"{statistics.median(rms):.3f}" if rms else "–"
        worst = f"{max(rms):.3f}" if rms else "–"
        wall = f"{statistics.median(walls):.1f}" if walls else "–"
        out.append(
            f"| {kind} | {value:g} | {len(group)} | {len(done)} | {len(group) - len(ok)} "
            f"| {med} | {worst} | {wall} |"
        )
    return out


__all__ = [
    "BASE_COLUMNS",
    "Grid",
    "GridError",
    "ResultTable",
    "RunSpec",
    "SweepSummary",
    "execute",
    "failed_row",
    "load_grid",
    "read_results",
    "robustness_map",
    "run_sweep",
    "summary_markdown",
]
