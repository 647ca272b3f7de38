"""Benchmark: the cost of one closed-loop step against Pinocchio's own floor, in one process.

The floor is what Pinocchio's C++ must do anyway for a step, called from Python on the same model
and state: ``computeJointJacobians + updateFramePlacements + computeGeneralizedGravity + aba``.
The product's step is one step of ``simulate`` (every subsystem's control law, the lambda
dynamics, ABA, integration and the recording of every sample), measured as the wall time of a run
divided by its steps: with the compiled loop (the default backend) and, for comparison, with the
Python reference path. All are the best of several warm repeats.

    python scripts/benchmark.py                 # every case
    python scripts/benchmark.py --case panda    # the cases whose name contains "panda"
    python scripts/benchmark.py --step-api      # one ctrl.step from Python; the MuJoCo 1 kHz loop
    python scripts/benchmark.py --cli           # what a whole `virtualarm` command costs
    python scripts/benchmark.py --realtime      # a paced 1 kHz loop for 60 s (scripts/realtime.py)

Prints a table, then one JSON line per case: robot, dof, arms, floor_us, step_us, ratio,
python_step_us.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time
import warnings

import numpy as np
import pinocchio as pin

from virtualarm_pin import VirtualArm, VirtualArmSystem, load_robot, simulate
from virtualarm_pin.model.planar import planar_n_urdf


def best_of(function, repeats: int) -> float:
    """Best wall time [s] of ``repeats`` calls (one warm-up call first)."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def floor_us(system: VirtualArmSystem, calls: int = 2000, repeats: int = 5) -> float:
    """Pinocchio's own cost of a step [us]."""
    model = system.model
    data = model.createData()
    q, v, tau = system.q0, np.zeros(model.nv), np.zeros(model.nv)

    def loop() -> None:
        for _ in range(calls):
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            pin.computeGeneralizedGravity(model, data, q)
            pin.aba(model, data, q, v, tau)

    return best_of(loop, repeats) / calls * 1e6


def step_us(system: VirtualArmSystem, steps: int = 2000, repeats: int = 5, backend: str = "native") -> float:
    """The product's cost of one closed-loop step, recording every sample [us]."""
    dt = 1e-4
    run = lambda: simulate(system, duration=steps * dt, dt=dt, backend=backend)  # noqa: E731
    return best_of(run, repeats) / steps * 1e6


def panda_case() -> tuple[str, VirtualArmSystem]:
    """erd:panda without fingers, 8 arms (every joint and the hand), xyz, Q2 (realtime.py's, no ball)."""
    from realtime import panda_system  # scripts/realtime.py, beside this file

    return "erd:panda", panda_system(ball=False)


#: The variants of the panda-hand case (issue 24's terms one at a time, then all).
ISSUE_24_TERMS = ("limits", "ratio", "circle", "all")


def panda_hand_case(on: str = "") -> tuple[str, VirtualArmSystem]:
    """erd:panda's hand alone at 1200 N/m (scripts/compare.py's arm), a fixed target, diagonal
    damping; ``on``: with one of issue 24's terms instead ("limits": the joint limits with braking
    and the velocity limits; "ratio": its damping from a ratio of 1; "circle": a circle with its
    feedforward) or all of them ("all")."""
    from virtualarm_pin.law.limits import LimitsConfig

    robot = load_robot("erd:panda", tip="panda_hand")
    circle = {"center": [0.4, 0.0, 0.5], "radius": 0.1, "normal": [1.0, 0.0, 0.0], "frequency": 0.5}
    everything = on == "all"
    arm = VirtualArm(
        name="hand",
        at="panda_hand",
        target={"circle": circle} if on in ("circle", "all") else [0.4, 0.1, 0.5],
        stiffness=1200.0,
        damping={"ratio": 1.0} if on in ("ratio", "all") else [16.4, 16.4, 13.1, 13.1, 4.1, 3.3, 1.6],
    )
    limits = LimitsConfig(joints=True, velocity=True) if on in ("limits", "all") else None
    q0 = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]
    name = "erd:panda hand, ratio+feedforward+limits" if everything else f"erd:panda hand {on}".strip()
    return name, VirtualArmSystem.build(robot, [arm], q0=q0, limits=limits)


def erd_case(name: str, tip: str | None, q0: list[float]) -> tuple[str, VirtualArmSystem]:
    """An example-robot-data arm with one arm per joint and one at the tip."""
    robot = load_robot(f"erd:{name}", tip=tip)
    arms = [
        VirtualArm(name=j, at=f"joint:{j}", target="initial", stiffness=5.0, damping=1.0)
        for j in robot.joint_names
    ]
    arms.append(VirtualArm(name="tip", at=robot.tip, target="initial", stiffness=100.0, damping=1.0))
    return f"erd:{name}", VirtualArmSystem.build(robot, arms, q0=q0, potential="joint_displacement")


def planar_case(links: int) -> tuple[str, VirtualArmSystem]:
    """A chain of planar5's links with two arms per link (its joint and its middle)."""
    robot = load_robot(planar_n_urdf(links))
    arms = []
    for i in range(1, links + 1):
        arms.append(
            VirtualArm(
                name=f"j{i}", at=f"joint:joint{i}", target="initial", axes="xy", stiffness=1.0, damping=0.1
            )
        )
        arms.append(
            VirtualArm(
                name=f"m{i}", at=f"link:link{i}@0.5", target="initial", axes="xy", stiffness=1.0, damping=0.1
            )
        )
    q0 = np.full(links, 0.1)
    return f"planar{links}", VirtualArmSystem.build(robot, arms, q0=q0, potential="joint_displacement")


def baxter_case(self_collision: bool, crossed: bool = False) -> tuple[str, VirtualArmSystem]:
    """erd:baxter's two arms (a tree, 14 joints), 16 arms: one per joint and one per gripper, both
    hands pulled toward a point in front; ``self_collision``: its SRDF's 509 pairs kept apart;
    ``crossed``: from the shoulders turned inward (the wrists 5.6 cm apart: pairs within d0)."""
    from virtualarm_pin.law.obstacles import AvoidanceConfig

    tips = ["left_gripper", "right_gripper"]
    robot = load_robot("erd:baxter", tips=tips, srdf="erd")
    arms = [
        VirtualArm(name=j, at=f"joint:{j}", target="initial", stiffness=5.0, damping={"ratio": 1.0})
        for j in robot.joint_names
    ]
    arms += [
        VirtualArm(name=t, at=t, target=[0.75, 0.0, 0.15], stiffness=300.0, damping={"ratio": 1.0})
        for t in tips
    ]
    untucked = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
    q0 = [-1.0, *untucked[1:], 1.0, *untucked[1:]] if crossed else untucked * 2
    name = "erd:baxter" + (", self-collision" if self_collision else "") + (", crossed" if crossed else "")
    avoidance = AvoidanceConfig(self_collision=self_collision)
    return name, VirtualArmSystem.build(robot, arms, q0=q0, avoidance=avoidance)


CASES = {
    "panda": panda_case,
    "panda-hand": panda_hand_case,
    **{f"panda-hand-{on}": functools.partial(panda_hand_case, on) for on in ISSUE_24_TERMS},
    "ur5": lambda: erd_case("ur5", None, [0.0, -1.0, 1.0, -1.0, 0.5, 0.0]),
    "kinova": lambda: erd_case("kinova", "j2s6s200_end_effector", [0.0, 2.9, 1.3, -2.07, 1.4, 0.0]),
    "baxter": lambda: baxter_case(False),
    "baxter-self": lambda: baxter_case(True),
    "baxter-crossed": lambda: baxter_case(False, crossed=True),
    "baxter-crossed-self": lambda: baxter_case(True, crossed=True),
    "planar5": lambda: planar_case(5),
    "planar10": lambda: planar_case(10),
    "planar20": lambda: planar_case(20),
    "planar40": lambda: planar_case(40),
}


def distributed_rows(counts: tuple[int, ...] = (1, 2, 5, 10), steps: int = 1000) -> list[dict]:
    """Per-step time of the closed loop with every arm in its own node process, over Unix
    datagrams (the default for spawned nodes) and over ZeroMQ on loopback TCP."""
    import tempfile
    from pathlib import Path

    from virtualarm_pin.distributed import run_distributed
    from virtualarm_pin.net import free_port
    from virtualarm_pin.scenario import Scenario

    rows = []
    base = Scenario.load("paper:fig5b").data
    for count in counts:
        data = json.loads(json.dumps(base))
        data["arms"] = data["arms"][-count:]  # the actual arm and count - 1 virtual ones
        data["sim"] = {"duration": steps * 2e-4, "dt": 2e-4}
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "nodes.toml"
            path.write_text(Scenario.from_dict(data).to_toml())
            scenario = Scenario.load(path)
            system = scenario.build()
            local = scenario.run(system=system).meta["wall_s"] / steps * 1e6
            datagrams = run_distributed(scenario, system).meta["wall_s"] / steps * 1e6
            tcp = f"tcp://127.0.0.1:{free_port()}"
            zeromq = run_distributed(scenario, system, endpoint=tcp).meta["wall_s"] / steps * 1e6
        rows.append(
            {
                "robot": "planar5",
                "dof": 5,
                "arms": count,
                "nodes": count,
                "in_process_us": round(local, 1),
                "step_us": round(datagrams, 1),
                "zeromq_tcp_us": round(zeromq, 1),
            }
        )
    return rows


def step_api_rows(steps: int = 5000, repeats: int = 5) -> list[dict]:
    """One ``ctrl.step(q, v, dt)`` from Python (numpy in and out) against the floor, per backend,
    and the MuJoCo loop at 1 kHz (step, qfrc_applied, mj_step; Panda, 8 arms, no contacts)."""
    from virtualarm_pin.scenario import Scenario

    _, system = panda_case()
    floor = floor_us(system, repeats=repeats)
    q, v = system.robot.to_angles(system.q0), np.zeros(system.model.nv)
    rows = []
    for backend in ("native", "python"):
        ctrl = system.controller(backend=backend)
        calls = steps if backend == "native" else steps // 10

        def loop() -> None:
            for _ in range(calls):
                ctrl.step(q, v, 1e-3)

        step = best_of(loop, repeats) / calls * 1e6
        rows.append(
            {"what": f"ctrl.step ({backend})", "floor_us": round(floor, 2), "us": round(step, 2)}
            | {"ratio": round(step / floor, 2)}
        )
    scenario = Scenario.load("examples/panda8.toml")
    scenario.data["sim"].update(plant="mujoco", duration=10.0, dt=1e-3)
    wall = min(scenario.run().meta["wall_s"] for _ in range(3))
    per_step = wall / 1e4 * 1e6
    rows.append(
        {"what": "MuJoCo loop, 10 s at 1 kHz", "floor_us": round(floor, 2), "us": round(per_step, 2)}
        | {"ratio": round(per_step / floor, 2), "real_time_factor": round(10.0 / wall, 1)}
    )
    return rows


def sweep_rows(runs: int = 40) -> list[dict]:
    """Sweep throughput [runs/s] on 1 and 2 local workers: fig3a, random targets, 200,000 steps.

    Each run is about half a second of compiled simulation (20 s at dt = 0.1 ms), so that the
    throughput measures the workers and not the cluster's start-up.
    """
    import tempfile
    from pathlib import Path

    from virtualarm_pin.tools.sweep import Sweep, run_sweep

    rows = []
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "sweep.toml"
        path.write_text(
            'base = "paper:fig3a"\n[random]\n'
            f"count = {runs}\nseed = 1\n"
            '"arms.0.target" = { low = [-1.0, 0.5, 0.0], high = [1.0, 1.5, 0.0] }\n'
            '[grid]\n"sim.dt" = [1e-4]\n"sim.record_every" = [10]\n'
        )
        sweep = Sweep.load(path)
        for workers in (1, 2):
            start = time.perf_counter()
            result = run_sweep(sweep, Path(folder) / f"out{workers}", workers=workers)
            wall = time.perf_counter() - start
            assert all(r["status"] == "ok" for r in result)
            rows.append(
                {
                    "workers": workers,
                    "runs": runs,
                    "steps": 200000,
                    "wall_s": round(wall, 1),
                    "runs_per_s": round(runs / wall, 3),
                }
            )
    return rows


PANDA_TOML = """
[robot]
urdf = "erd:panda"
tip = "panda_hand"
[initial]
q = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
[potential]
kind = "joint_displacement"
{arms}
[[arms]]
name = "hand"
at = "panda_hand"
target = [0.4, 0.3, 0.5]
stiffness = 100.0
damping = [2.0, 2.0, 1.5, 1.5, 0.5, 0.3, 0.1]
[sim]
duration = {duration}
dt = 0.001
"""
PLANAR_TOML = """
[robot]
urdf = "{urdf}"
[initial]
q = {q0}
[potential]
kind = "joint_displacement"
{arms}
[sim]
duration = {duration}
dt = 0.001
"""


def command_s(args: list[str], repeats: int = 5) -> float:
    """Best wall time [s] of a ``virtualarm`` command, as a user runs it (its console script)."""
    import shutil
    import subprocess
    import sys

    script = shutil.which("virtualarm")
    command = [script] if script else [sys.executable, "-m", "virtualarm_pin.cli"]

    def run() -> None:
        subprocess.run([*command, *args], check=True, capture_output=True)

    return best_of(run, repeats)


def cli_rows(repeats: int = 5) -> list[dict]:
    """Whole-command figures: fig3b and info wall times, the command's per-step cost, writing."""
    import tempfile
    from pathlib import Path

    from virtualarm_pin import Result, Scenario

    rows = []
    with tempfile.TemporaryDirectory() as folder:
        out = str(Path(folder) / "f.npz")
        for what, args in (
            ("simulate paper:fig3b", ["simulate", "paper:fig3b", "--out", out, "--quiet"]),
            ("info paper:fig3b", ["info", "paper:fig3b"]),
        ):
            rows.append({"what": what, "wall_s": round(command_s(args, repeats), 3)})
        panda_arms = "".join(
            f'[[arms]]\nname = "j{j}"\nat = "joint:panda_joint{j}"\ntarget = "initial"\nstiffness = 5.0\n'
            f"damping = [2.0, 2.0, 1.5, 1.5, 0.5, 0.3, 0.1]\n"
            for j in range(1, 8)
        )
        urdf = Path(folder) / "planar40.urdf"
        urdf.write_text(planar_n_urdf(40))
        planar_arms = "".join(
            f'[[arms]]\nname = "{kind}{i}"\nat = "{at}"\ntarget = "initial"\naxes = "xy"\nstiffness = 1.0\n'
            f"damping = 0.1\n"
            for i in range(1, 41)
            for kind, at in (("j", f"joint:joint{i}"), ("m", f"link:link{i}@0.5"))
        )
        cases = {
            "erd:panda, 8 arms": lambda d: PANDA_TOML.format(arms=panda_arms, duration=d),
            "planar40, 80 arms": lambda d: PLANAR_TOML.format(
                urdf=urdf, q0=[0.1] * 40, arms=planar_arms, duration=d
            ),
        }
        for what, text in cases.items():
            walls = []
            for duration in (0.2, 20.2):
                path = Path(folder) / f"s{duration}.toml"
                path.write_text(text(duration))
                walls.append(command_s(["simulate", str(path), "--out", out, "--quiet"], repeats))
            system = Scenario.load(Path(folder) / "s0.2.toml").build()
            per_step = (walls[1] - walls[0]) / 20000 * 1e6
            floor = floor_us(system, repeats=repeats)
            result = Result.load(out)  # the 20.2 s run: 20,201 samples
            saves = {
                compress: best_of(lambda c=compress: result.save(Path(folder) / "w.npz", compress=c), 3)
                / len(result.t)
                * 1e6
                for compress in (False, True)
            }
            rows.append(
                {
                    "what": f"per step of the command, {what}",
                    "step_us": round(per_step, 2),
                    "floor_us": round(floor, 2),
                    "ratio": round(per_step / floor, 2),
                    "write_sample_us": round(saves[False], 3),
                    "write_sample_compressed_us": round(saves[True], 3),
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", action="append", help="run only cases whose name contains this")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--nodes", action="store_true", help="only the distributed cases (1, 2, 5, 10 nodes)")
    parser.add_argument("--sweep", action="store_true", help="only the sweep throughput (1 and 2 workers)")
    parser.add_argument("--step-api", action="store_true", help="only the step API and the MuJoCo loop")
    parser.add_argument("--cli", action="store_true", help="only the whole-command figures")
    parser.add_argument("--realtime", action="store_true", help="only the paced 1 kHz loop (realtime.py)")
    args = parser.parse_args()
    if args.realtime:
        from realtime import print_rows, realtime_rows  # scripts/realtime.py, beside this file

        print_rows(realtime_rows(60.0))
        return
    if args.cli:
        print(f"nproc {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}")
        for r in cli_rows(args.repeats):
            if "wall_s" in r:
                print(f"{r['what']:<44s} {r['wall_s']:.3f} s wall")
            else:
                print(
                    f"{r['what']:<44s} {r['step_us']:7.2f} us = {r['ratio']:.2f}x the floor "
                    f"({r['floor_us']:.2f} us); writing a sample {r['write_sample_us']:.3f} us "
                    f"({r['write_sample_compressed_us']:.2f} us compressed)"
                )
            print(json.dumps(r))
        return
    if args.step_api:
        warnings.simplefilter("ignore")
        print(f"nproc {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}")
        for r in step_api_rows():
            extra = f"  ({r['real_time_factor']}x real time)" if "real_time_factor" in r else ""
            print(
                f"{r['what']:<28s} floor {r['floor_us']:6.2f} us {r['us']:8.2f} us {r['ratio']:6.2f}x{extra}"
            )
            print(json.dumps(r))
        return
    if args.sweep:
        rows = sweep_rows()
        for r in rows:
            print(json.dumps(r))
        print(f"2 workers / 1 worker: {rows[1]['runs_per_s'] / rows[0]['runs_per_s']:.2f}x")
        return
    if args.nodes:
        rows = distributed_rows()
        print(f"nproc {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}")
        print(f"{'nodes':>5} {'in-process [us]':>16} {'datagrams [us]':>15} {'ZeroMQ TCP [us]':>16}")
        for r in rows:
            times = f"{r['in_process_us']:>16.1f} {r['step_us']:>15.1f} {r['zeromq_tcp_us']:>16.1f}"
            print(f"{r['nodes']:>5} {times}")
        for r in rows:
            print(json.dumps(r))
        return
    warnings.simplefilter("ignore")
    rows = []
    for key, make in CASES.items():
        if args.case and not any(c in key for c in args.case):
            continue
        robot, system = make()
        floor = floor_us(system, repeats=args.repeats)
        step = step_us(system, steps=args.steps, repeats=args.repeats)
        python = step_us(system, steps=args.steps // 4, repeats=3, backend="python")
        rows.append(
            {
                "robot": robot,
                "dof": system.robot.dof,
                "arms": system.n_arms,
                "floor_us": round(floor, 2),
                "step_us": round(step, 2),
                "ratio": round(step / floor, 2),
                "python_step_us": round(python, 1),
            }
        )
    print(f"nproc {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}")
    print(
        f"{'robot':<12} {'dof':>4} {'arms':>5} {'floor [us]':>11} {'step [us]':>10} {'ratio':>6} "
        f"{'python [us]':>12}"
    )
    for r in rows:
        print(
            f"{r['robot']:<12} {r['dof']:>4} {r['arms']:>5} {r['floor_us']:>11.2f} {r['step_us']:>10.2f} "
            f"{r['ratio']:>6.2f} {r['python_step_us']:>12.1f}"
        )
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
