"""Sweeps: many runs of one base scenario on Dask (docs/sweeps.md).

A sweep file names a base scenario and what varies: ``[grid]`` (every combination of lists of
values) and/or ``[random]`` (``count`` draws, uniform between ``low`` and ``high``, seeded), each
keyed by a dotted path into the scenario (``"arms.0.stiffness"``, ``"sim.dt"``; list indices count
from 0). Each random draw is combined with each grid point; run numbers follow that order, so they
are stable across ``--resume``.

Every variant runs as its own simulation on a Dask cluster: by default a LocalCluster on this
machine (one single-threaded worker process per core, BLAS threads set to 1, bound to
127.0.0.1), or an existing scheduler. Workers rebuild the robot from the scenario (its URDF text
or name) once per process and reuse it. Rows are written to ``DIR/results.parquet`` as they
arrive; a run that raises, produces non-finite values or kills its worker is recorded as failed
with its reason, and the others complete.
"""

from __future__ import annotations

import copy
import itertools
import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from virtualarm_pin.ending import patient
from virtualarm_pin.exceptions import ParameterError, ScenarioError, VirtualArmError
from virtualarm_pin.law.subsystem import REPORTS
from virtualarm_pin.scenario import Scenario, tomllib
from virtualarm_pin.tools.sweep_store import RESULTS, fingerprint, open_folder, robot_files, write_results

REACHED = 0.01  # [m]: "reached" means within 1 cm


def set_path(data: Any, path: str, value: Any, where: str = "") -> None:
    """Set ``data[a][b]...`` for the dotted ``path`` "a.b..." (list indices as numbers)."""
    keys = path.split(".")
    node = data
    for depth, key in enumerate(keys):
        last = depth == len(keys) - 1
        if isinstance(node, list):
            if not key.isdigit() or int(key) >= len(node):
                raise ScenarioError(f"{where}{path}", f"{key!r} is not an index of a list of {len(node)}")
            key_or_index: Any = int(key)
        elif isinstance(node, dict):
            if not last and key not in node:
                raise ScenarioError(f"{where}{path}", f"{key!r} does not exist in the base scenario")
            key_or_index = key
        else:
            raise ScenarioError(f"{where}{path}", f"{'.'.join(keys[:depth])} is not a table or a list")
        if last:
            node[key_or_index] = value
        else:
            node = node[key_or_index]


def _segment(value: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
    """The two ends of a ``between`` segment: two lists of the same length of finite numbers."""
    try:
        a, b = (np.asarray(v, dtype=float) for v in value)
    except (TypeError, ValueError):
        a = b = np.array([np.nan])
    if a.shape != b.shape or a.ndim != 1 or not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ScenarioError(where, f"must be two points [A, B] of the same length, got {value!r}")
    return a, b


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file.

    Attributes:
        base: the base scenario.
        grid: dotted path -> list of values.
        random: dotted path -> (low, high) (numbers or lists of numbers), or an ``at`` form
            whose position in a random posture within the joint limits is drawn (reachable), or
            ("between", A, B): a point drawn uniformly on the segment from A to B.
        count, seed: number of random draws and their seed.

    """

    base: Scenario
    grid: dict[str, list[Any]] = field(default_factory=dict)
    random: dict[str, Any] = field(default_factory=dict)
    count: int = 0
    seed: int = 0
    source: str = "<sweep>"
    _cache: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def load(cls, path: str | Path) -> Sweep:
        """Read and check a sweep file."""
        path = Path(path)
        where = f"{path}: "
        if not path.is_file():
            raise ScenarioError(str(path), "sweep file does not exist")
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(str(path), f"not valid TOML: {exc}") from None
        unknown = set(data) - {"base", "grid", "random"}
        if unknown:
            raise ScenarioError(f"{where}{sorted(unknown)[0]}", "unknown key; valid: base, grid, random")
        if not isinstance(data.get("base"), str):
            raise ScenarioError(f"{where}base", "must name the base scenario (a path or paper:<name>)")
        base_name = data["base"]
        if not base_name.startswith("paper:") and not Path(base_name).is_absolute():
            base_name = str(path.parent / base_name)
        base = Scenario.load(base_name)
        grid = data.get("grid", {})
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise ScenarioError(f"{where}grid.{key}", "must be a non-empty list of values")
        random = dict(data.get("random", {}))
        count, seed = random.pop("count", 0), random.pop("seed", 0)
        if not isinstance(count, int) or count < 0 or (random and count < 1):
            raise ScenarioError(f"{where}random.count", f"must be a whole number >= 1, got {count!r}")
        ranges: dict[str, Any] = {}
        for key, spec in random.items():
            if isinstance(spec, dict) and set(spec) == {"low", "high"}:
                ranges[key] = (spec["low"], spec["high"])
            elif isinstance(spec, dict) and set(spec) == {"reachable"} and isinstance(spec["reachable"], str):
                ranges[key] = spec["reachable"]  # an `at` point, placed by a random posture
            elif isinstance(spec, dict) and set(spec) == {"between"}:
                ranges[key] = ("between", *_segment(spec["between"], f"{where}random.{key}.between"))
            else:
                raise ScenarioError(
                    f"{where}random.{key}",
                    'must be { low = ..., high = ... }, { reachable = "<at form>" } or { between = [A, B] }',
                )
        sweep = cls(
            base=base, grid=grid, random=ranges, count=count if ranges else 0, seed=seed, source=str(path)
        )
        sweep.scenario_data(dict.fromkeys([*grid, *ranges]))  # every path must exist in the base
        return sweep

    def fingerprint(self) -> str:
        """A hash of what makes its runs: the base and its robot's files, the grid, the draws, their seed."""
        spec = {"base": self.base.data, "grid": self.grid, "random": self.random, "count": self.count}
        return fingerprint(spec | {"seed": self.seed, "files": robot_files(self._robot())})

    def variants(self) -> list[tuple[int, dict[str, Any]]]:
        """(run, overrides) of every run: each random draw with each grid point."""
        rng = np.random.default_rng(self.seed)
        draws: list[dict[str, Any]] = [{}]
        if self.random:
            draws = []
            for _ in range(self.count):
                draw = {}
                for key, spec in self.random.items():
                    if isinstance(spec, str):
                        draw[key] = self._reachable(spec, rng)
                    elif spec[0] == "between":
                        _, a, b = spec
                        draw[key] = (a + rng.uniform() * (b - a)).tolist()
                    else:
                        low, high = (np.asarray(v, dtype=float) for v in spec)
                        draw[key] = rng.uniform(low, high).tolist()
                draws.append(draw)
        keys = list(self.grid)
        points = [dict(zip(keys, combo)) for combo in itertools.product(*(self.grid[k] for k in keys))]
        runs = [{**draw, **point} for draw in draws for point in points]
        return list(enumerate(runs))

    def _reachable(self, at: str, rng: np.random.Generator) -> list[float]:
        """World position [m] of the point ``at`` in a random posture: a target it can reach.

        The posture is drawn uniformly within the joint limits (unlimited joints within +-pi).
        """
        import pinocchio as pin

        from virtualarm_pin.model.placement import point_on_chain

        robot = self._robot()
        lower, upper = robot.limits()
        angles = rng.uniform(
            np.where(np.isfinite(lower), lower, -np.pi), np.where(np.isfinite(upper), upper, np.pi)
        )
        data = robot.model.createData()
        pin.forwardKinematics(robot.model, data, robot.to_q(angles))
        joint, _, placement = point_on_chain(robot.model, at, tip=robot.tips, where=self.source)
        return (data.oMi[joint] * placement).translation.tolist()

    def _robot(self) -> Any:
        if "robot" not in self._cache:
            self._cache["robot"] = self.base.load_robot()
        return self._cache["robot"]

    def scenario_data(self, overrides: dict[str, Any]) -> dict[str, Any]:
        """The base scenario's data with ``overrides`` applied."""
        data = copy.deepcopy(self.base.data)
        for key, value in overrides.items():
            set_path(data, key, value, where=f"{self.source}: ")
        return data


_ROBOTS: dict[str, Any] = {}


def time_to_reach(result: Any, tolerance: float = REACHED) -> float:
    """First time [s] from which the actual arm stays within ``tolerance`` [m]; nan if never."""
    axes = ["xyz".index(a) for a in result.axes[result.actual]]
    gap = result.X[:, result.actual, axes] - result.X_target[:, result.actual, axes]
    outside = np.nonzero(np.linalg.norm(gap, axis=1) >= tolerance)[0]
    if not outside.size:
        return 0.0
    return float(result.t[outside[-1] + 1]) if outside[-1] + 1 < len(result.t) else float("nan")


def run_variant(
    run: int, data: dict[str, Any], base_dir: str, *, exit_process: bool = False
) -> dict[str, Any]:
    """Simulate one variant; return its row (never raises for a bad variant).

    Args:
        run: the run number.
        data: the scenario data of this variant.
        base_dir: folder of the base scenario (relative URDF paths).
        exit_process: end the worker process instead (fault injection for tests).

    """
    if exit_process:
        os._exit(17)
    start = time.perf_counter()
    row: dict[str, Any] = {"run": run, "status": "ok", "error": ""}
    try:
        scenario = Scenario.from_dict(data, source=f"run {run}", base_dir=Path(base_dir))
        key = json.dumps(scenario.data["robot"], sort_keys=True) + str(scenario.base_dir)
        if key not in _ROBOTS:  # once per worker process
            _ROBOTS[key] = scenario.load_robot()
        result = scenario.run(system=scenario.build(robot=_ROBOTS[key]))
        errors = result.final_errors()
        summary = result.summary()
        row.update(
            final_error_max=float(errors.max()),
            final_error_tip=float(errors[result.actual]),
            H_max_rise=summary.H_max_rise,
            H_cumulative_rise=summary.H_cumulative_rise,
            certified=summary.certified,
            not_certified_because="; ".join(summary.not_certified_because),
            H_worst_step_t=result.meta.get("H_worst_step_t") or float("nan"),
            tank_lowest_J=summary.tank[1] if summary.tank is not None else float("nan"),
            tank_clock_lag_s=summary.tank[2] if summary.tank is not None else float("nan"),
            beyond_limits=sum(summary.beyond_limits.values()),
            clamped_steps=sum(e + r for e, r in summary.clamped.values()),
            tracking_rms=max((rms for rms, _ in summary.tracking.values()), default=float("nan")),
            tracking_max=max((worst for _, worst in summary.tracking.values()), default=float("nan")),
            time_to_1cm_s=time_to_reach(result),
            **{key: value for kind in REPORTS for key, value in kind.sweep_columns(summary.kinds).items()},
            final_q=result.q[-1].tolist(),
        )
    except VirtualArmError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - start
    return row


SWEEP_HINT = "sweeps need Dask, pandas and pyarrow: pip install 'virtualarm_pin[sweep]'"


def require_sweep_extra() -> None:
    """Refuse in one line where the ``[sweep]`` extra is not installed.

    Raises:
        ParameterError: Dask, pandas or pyarrow cannot be imported, with how to install them.

    """
    try:
        import dask  # noqa: F401
        import distributed  # noqa: F401
        import pandas  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError:
        raise ParameterError("sweep", SWEEP_HINT) from None


def run_sweep(
    sweep: Sweep,
    out_dir: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    report: Callable[[str], None] | None = None,
    exit_runs: Sequence[int] = (),
    overwrite: bool = False,
) -> list[dict[str, Any]]:
    """Run every variant of ``sweep`` on Dask; write and return the rows.

    Args:
        sweep: the sweep.
        out_dir: where ``results.parquet`` goes.
        scheduler: ``tcp://HOST:PORT`` of an existing Dask scheduler; default a LocalCluster.
        workers: LocalCluster worker processes (default: one per core).
        resume: skip the runs already in ``out_dir`` (refused where the sweep changed since).
        overwrite: replace what ``out_dir`` holds (a folder that holds anything needs it, or resume).
        report: called with a progress line now and then.
        exit_runs: runs whose worker process exits (fault injection for tests).

    """
    require_sweep_extra()
    os.environ.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    from dask import config
    from distributed import Client

    out = Path(out_dir)
    path = out / RESULTS
    params = dict(sweep.variants())
    rows = open_folder(out, sweep.fingerprint(), params, resume=resume, overwrite=overwrite)
    done = {int(r["run"]) for r in rows}
    todo = [run for run in params if run not in done]
    # a run that kills its worker is not retried by Dask (we retry it once ourselves), and a
    # worker holds only the task it runs, so that no innocent task dies with it
    settings = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}
    with config.set(settings):
        cluster = _local_cluster(workers) if scheduler is None else None
        client = Client(scheduler or cluster)
        try:
            _gather(client, sweep, params, todo, rows, path, exit_runs, report)
        finally:
            with patient(lambda: None):  # a second Ctrl-C waits for the rows and the cluster
                if rows:
                    write_results(rows, path)
                client.close()
                if cluster is not None:
                    cluster.close()
    return sorted(rows, key=lambda r: r["run"])


def _local_cluster(workers: int | None) -> Any:
    """A Dask LocalCluster on loopback: one single-threaded worker process per core by default."""
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=workers or os.cpu_count() or 1,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",  # its HTTP side on loopback too, a free port
        silence_logs=logging.CRITICAL,  # Dask's own tracebacks (e.g. a late heartbeat at
        # shutdown) stay out of the user's terminal; every failed run is a row with its reason
    )


def _gather(
    client: Any,
    sweep: Sweep,
    params: dict[int, dict[str, Any]],
    todo: list[int],
    rows: list[dict[str, Any]],
    path: Path,
    exit_runs: Sequence[int],
    report: Callable[[str], None] | None,
) -> None:
    """Submit the runs ``todo``, append a row per run to ``rows`` as each ends, write them now and then.

    A run that kills its worker is not retried by Dask (allowed-failures 0): it is submitted once
    more, alone, since it may have died with a neighbour; a second death is its row's error.
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    attempts: dict[int, int] = {}

    def submit(run: int) -> Any:
        attempts[run] = attempts.get(run, 0) + 1
        return client.submit(
            run_variant,
            run,
            sweep.scenario_data(params[run]),
            str(sweep.base.base_dir),
            exit_process=run in exit_runs,
            pure=False,
            key=f"run-{run}-{attempts[run]}",
        )

    futures = {submit(run): run for run in todo}
    pending = as_completed(futures)
    start, last_write, failed, count = time.monotonic(), 0.0, 0, 0
    for future in pending:
        run = futures[future]
        try:
            row = future.result()
        except KilledWorker:
            if attempts[run] < 2:  # it may have died with a neighbour: once more, alone
                retry = submit(run)
                futures[retry] = run
                pending.add(retry)
                continue
            row = {"run": run, "status": "failed", "error": "the run killed its worker process"}
        except Exception as exc:
            row = {"run": run, "status": "failed", "error": f"{type(exc).__name__}: {exc}"}
        row.setdefault("wall_s", float("nan"))
        row.update(params[run])
        row["params"] = json.dumps(params[run], sort_keys=True)  # what a resume checks
        rows.append(row)
        count += 1
        failed += row["status"] != "ok"
        now = time.monotonic()
        if now - last_write > 2.0 or count == len(todo):
            write_results(rows, path)
            last_write = now
        if report is not None:
            rate = count / max(now - start, 1e-9)
            report(
                f"{count - failed} done, {failed} failed, {len(todo) - count} remaining, {rate:.2f} runs/s"
            )
