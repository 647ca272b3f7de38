"""Sweeps on Dask (loopback only; every process started here is stopped)."""

from __future__ import annotations

import shutil
import signal
import subprocess

import numpy as np
import pandas as pd
import pytest

from virtualarm_pin.cli import main
from virtualarm_pin.net import free_port
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.tools.sweep import Sweep, run_sweep
from virtualarm_pin.tools.sweep_store import RESULTS, read_results

GRID = """
base = "paper:fig3a"
[grid]
"arms.0.stiffness" = [[300.0, 100.0], [100.0, 100.0], [200.0, 200.0]]
"arms.0.target" = [[0.0, 1.5, 0.0], [0.5, 1.2, 0.0]]
"sim.duration" = [0.3, 0.6]
"""


@pytest.fixture
def grid(tmp_path) -> Sweep:
    path = tmp_path / "grid.toml"
    path.write_text(GRID)
    return Sweep.load(path)


def in_process(sweep: Sweep) -> dict[int, np.ndarray]:
    return {run: Scenario.from_dict(sweep.scenario_data(o)).run().q[-1] for run, o in sweep.variants()}


def test_grid_on_two_local_workers_equals_the_runs_one_by_one(tmp_path, grid):
    rows = run_sweep(grid, tmp_path / "out", workers=2)
    assert [r["run"] for r in rows] == list(range(12)) and all(r["status"] == "ok" for r in rows)
    expected = in_process(grid)
    for row in rows:
        assert np.array_equal(row["final_q"], expected[row["run"]])
    table = pd.read_parquet(tmp_path / "out" / RESULTS)
    assert {
        "run",
        "status",
        "error",
        "arms.0.stiffness",
        "sim.duration",
        "final_error_max",
        "H_max_rise",
        "certified",
        "not_certified_because",
        "H_worst_step_t",
        "tank_lowest_J",
        "tank_clock_lag_s",
        "wall_s",
        "time_to_1cm_s",
    } <= set(table.columns)
    assert list(table.loc[table.run == 3, "arms.0.stiffness"].iloc[0]) == [300.0, 100.0]


def test_an_invalid_run_and_a_crashing_run_fail_alone(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(
        'base = "paper:fig3a"\n[grid]\n"arms.0.stiffness" = [300.0, -1.0, 100.0, 50.0]\n'
        '"sim.duration" = [0.2]\n'
    )
    rows = run_sweep(Sweep.load(path), tmp_path / "out", workers=2, exit_runs=[2])
    status = {r["run"]: (r["status"], r["error"]) for r in rows}
    assert status[1][0] == "failed" and "stiffness must be positive" in status[1][1]
    assert status[2] == ("failed", "the run killed its worker process")
    assert status[0][0] == status[3][0] == "ok"


def test_resume_runs_only_the_missing_rows(tmp_path, grid):
    out = tmp_path / "out"
    run_sweep(grid, out, workers=2)
    kept = read_results(out)[:5]
    pd.DataFrame(kept).to_parquet(out / RESULTS, index=False)  # as if interrupted after 5 rows
    lines: list[str] = []
    rows = run_sweep(grid, out, workers=2, resume=True, report=lines.append)
    assert len(lines) == 7 and len(rows) == 12
    assert [r["wall_s"] for r in rows[:5]] == [r["wall_s"] for r in kept]


def test_an_existing_scheduler_gives_the_same_results(tmp_path, grid):
    dask = shutil.which("dask") or pytest.fail("the dask command line (distributed) is missing")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = subprocess.Popen(
        [
            dask,
            "worker",
            address,
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--host",
            "127.0.0.1",
            "--no-dashboard",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        from distributed import Client

        client = Client(address, timeout=60)  # waits for the scheduler
        client.wait_for_workers(1, timeout=60)  # and its worker: a busy machine starts them slowly
        client.close()
        rows = run_sweep(grid, tmp_path / "remote", scheduler=address)
    finally:
        for process in (worker, scheduler):
            process.terminate()
            process.wait(timeout=20)
    expected = in_process(grid)
    assert all(np.array_equal(r["final_q"], expected[r["run"]]) for r in rows)


def test_random_draws_are_seeded_and_combined_with_the_grid(tmp_path):
    path = tmp_path / "random.toml"
    path.write_text(
        'base = "paper:fig3a"\n[grid]\n"sim.duration" = [0.1, 0.2]\n[random]\ncount = 3\nseed = 7\n'
        '"arms.0.target" = { low = [-1.0, 0.5, 0.0], high = [1.0, 1.5, 0.0] }\n'
    )
    variants = Sweep.load(path).variants()
    assert len(variants) == 6 and variants == Sweep.load(path).variants()
    targets = np.array([o["arms.0.target"] for _, o in variants])
    assert np.all(targets[:, 0] >= -1) and np.all(targets[:, 1] <= 1.5) and np.all(targets[:, 2] == 0)
    assert np.array_equal(targets[0], targets[1]) and not np.array_equal(targets[0], targets[2])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[grid]\n"sim.dt" = [0.001]\n', "base: must name the base scenario"),
        ('base = "paper:nope"\n', "no such bundled scenario"),
        ('base = "paper:fig3a"\n[grid]\n"arms.5.stiffness" = [1.0]\n', "is not an index of a list"),
        ('base = "paper:fig3a"\n[grid]\n"nothere.x" = [1.0]\n', "does not exist in the base scenario"),
        ('base = "paper:fig3a"\nextra = 1\n', "unknown key"),
    ],
)
def test_bad_sweep_files(tmp_path, capsys, text, message):
    path = tmp_path / "s.toml"
    path.write_text(text)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_cli_sweep_prints_the_summary(tmp_path, capsys):
    path = tmp_path / "grid.toml"
    path.write_text(GRID.replace('"sim.duration" = [0.3, 0.6]', '"sim.duration" = [0.2]'))
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "6 runs of paper:fig3a" in out and "6 ok, 0 failed" in out


def test_reachable_targets_are_points_of_random_postures():
    from pathlib import Path

    import pinocchio as pin

    sweep = Sweep.load(Path(__file__).resolve().parent.parent / "examples" / "panda_workspace.toml")
    variants = sweep.variants()
    assert len(variants) == 500 and variants[:3] == sweep.variants()[:3]
    robot = sweep.base.load_robot()
    lower, upper = robot.limits()
    rng = np.random.default_rng(2026)  # the file's seed: the same postures, drawn again here
    data = robot.model.createData()
    hand = robot.model.getFrameId("panda_hand")
    for _, overrides in variants[:20]:
        angles = rng.uniform(lower, upper)
        assert np.all(angles >= lower) and np.all(angles <= upper)
        pin.framesForwardKinematics(robot.model, data, robot.to_q(angles))
        assert np.allclose(overrides["arms.7.target"], data.oMf[hand].translation, atol=1e-12)


def test_the_core_install_needs_no_sweep_extra(tmp_path, capsys, monkeypatch):
    """Dask, pandas and pyarrow are the [sweep] extra: nothing else imports them, and without them
    `virtualarm sweep` says in one line how to install them."""
    import sys as system

    probe = "import sys, virtualarm_pin, virtualarm_pin.cli, virtualarm_pin.distributed; "
    probe += "print(sorted(m for m in ('dask', 'distributed', 'pandas', 'pyarrow') if m in sys.modules))"
    loaded = subprocess.run([system.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert loaded.stdout.strip() == "[]"
    for name in ("dask", "distributed", "pandas", "pyarrow"):
        monkeypatch.setitem(system.modules, name, None)  # as if not installed
    path = tmp_path / "s.toml"
    path.write_text('base = "paper:fig3a"\n[grid]\n"sim.duration" = [0.1]\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'virtualarm_pin[sweep]'" in err[0]


SMALL = """
base = "paper:fig3a"
[random]
count = 3
seed = {seed}
"arms.0.target" = {{ low = [-1.0, 0.5, 0.0], high = [1.0, 1.5, 0.0] }}
[grid]
"sim.duration" = [0.1]
"""


def test_a_resume_of_a_changed_sweep_is_refused_naming_the_first_difference(tmp_path, capsys):
    """Seed 1 -> 2 between a run and its resume: the old rows would have sat under the new
    run numbers, silently. Now: one line naming the run and the key, exit 2."""
    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(SMALL.format(seed=1))
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 0
    rows = read_results(out)
    assert all(isinstance(r["params"], str) for r in rows)
    before = (out / RESULTS).read_bytes()
    path.write_text(SMALL.format(seed=2))
    capsys.readouterr()
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the sweep file changed: run 0's arms.0.target was [" in err[0]
    path.write_text(SMALL.format(seed=1).replace("paper:fig3a", "paper:fig3b"))  # the base changes
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--resume"]) == 2
    assert "its base scenario or settings" in capsys.readouterr().err
    assert (out / RESULTS).read_bytes() == before  # nothing touched


def test_a_folder_that_holds_anything_needs_resume_or_overwrite(tmp_path, capsys):
    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(SMALL.format(seed=1))
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 2
    assert "is not empty: --resume to go on with its runs, --overwrite" in capsys.readouterr().err
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--overwrite"]) == 0
    assert len(read_results(out)) == 3 and (out / "notes.txt").read_text() == "mine"


def test_a_damaged_results_file_is_one_line(tmp_path, capsys):
    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(SMALL.format(seed=1))
    out.mkdir()
    (out / RESULTS).write_bytes(b"PAR1" + b"\x00" * 100)
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{out / RESULTS} is damaged" in err[0]


def test_a_tree_scenario_sweeps_unchanged_with_its_self_pairs(tmp_path):
    """The dual Panda (a composed tree, a relative task) with self-collision avoidance, on Dask."""
    from pathlib import Path

    example = Path(__file__).resolve().parent.parent / "examples" / "dual_panda.toml"
    base = tmp_path / "dual_panda.toml"
    base.write_text(example.read_text() + "\n[avoidance]\nself = true\n")
    path = tmp_path / "tree.toml"
    grid = '[grid]\n"arms.1.stiffness" = [600.0, 1200.0]\n"sim.duration" = [0.3]\n'
    path.write_text(f'base = "{base}"\n{grid}')
    sweep = Sweep.load(path)
    rows = run_sweep(sweep, tmp_path / "out", workers=2)
    assert [r["status"] for r in rows] == ["ok", "ok"], rows
    expected = in_process(sweep)
    for row in rows:
        assert np.array_equal(row["final_q"], expected[row["run"]])
        assert 0 < row["self_clearance_min"] < np.inf


def test_a_resume_after_the_robots_file_changed_is_refused(tmp_path, capsys):
    """A link of the URDF the base names edited 0.5 -> 0.9 m: the resume mixed rows of two robots."""
    from virtualarm_pin.model.planar import planar_urdf

    urdf = tmp_path / "arm.urdf"
    urdf.write_text(planar_urdf("arm", lengths=[0.5, 0.4], masses=[1.0, 0.8]))
    base = tmp_path / "base.toml"
    base.write_text(
        '[robot]\nurdf = "arm.urdf"\n[[arms]]\nname = "end"\nat = "tip"\ntarget = [0.3, 0.5, 0.0]\n'
        'axes = "xy"\nstiffness = 50.0\ndamping = 5.0\n[sim]\nduration = 0.1\n'
    )
    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(f'base = "{base}"\n[grid]\n"arms.0.stiffness" = [50.0, 60.0]\n')
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 0
    before = (out / RESULTS).read_bytes()
    urdf.write_text(planar_urdf("arm", lengths=[0.9, 0.4], masses=[1.0, 0.8]))
    capsys.readouterr()
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the sweep changed since" in err[0]
    (out / "sweep.json").unlink()  # the check skipped before
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has runs but no sweep.json" in err[0]
    assert (out / RESULTS).read_bytes() == before


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda f: f.drop(columns=["run"]), "has no run number"),
        (lambda f: f.drop(columns=["status"]), "has no status"),
        (lambda f: f.assign(status=1.5), "has no status"),
        (lambda f: f.assign(params="{not json"), "keeps no parameters as JSON"),
        (lambda f: f.assign(run=f["run"].astype(float)), "has no run number"),
        (lambda f: pd.concat([f, f]), "repeats run 0"),
    ],
    ids=["no-run", "no-status", "status-type", "params", "run-type", "duplicates"],
)
def test_a_results_file_that_is_no_sweeps_is_one_line(tmp_path, capsys, damage, message):
    """Tracebacks in 7 of 16 damaged variants; duplicated rows gave exit 0 and "24 ok" for 12 runs."""
    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(SMALL.format(seed=1))
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1"]) == 0
    damage(pd.read_parquet(out / RESULTS)).to_parquet(out / RESULTS, index=False)
    capsys.readouterr()
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is no sweep's results" in err[0] and message in err[0], err


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM])
def test_a_sweep_ends_in_one_line_on_a_signal(tmp_path, number):
    """Ctrl-C: a 20-line traceback; SIGTERM: a leaked-semaphore warning. Now one line, the rows kept."""
    import sys
    import time

    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(GRID.replace("[0.3, 0.6]", "[30.0, 60.0]"))  # some 10 s of runs: a signal mid-way
    process = subprocess.Popen(
        [sys.executable, "-m", "virtualarm_pin.cli", "sweep", str(path), "--out", str(out), "--workers", "1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGINT, signal.SIGTERM)],
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / "results.parquet").exists() and time.monotonic() < deadline:  # runs are done
            time.sleep(0.2)
        process.send_signal(number)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    assert "Traceback" not in stderr and "leaked" not in stderr, stderr
    assert lines[-1].startswith("virtualarm: sweep interrupted; the runs done are in"), stderr
    assert 0 < len(read_results(out)) < 12
