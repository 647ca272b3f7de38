"""Real-time figures of the step API: a paced 1 kHz loop (issue 26, section 3).

The loop: erd:panda with 8 arms (one per joint, one on the hand pulled toward a target, the
benchmark's layout) and a ball obstacle off the hand's way (the avoidance's broad phase runs
every step), the compiled controller through the step API (``ctrl.step(q, v, dt)``), the plant
Pinocchio's ABA with semi-implicit Euler in the same Python loop. Each tick has a deadline
k * period from the start; the loop spins until it (or sleeps until shortly before it and spins
the rest, the third run). Measured
per tick: the step's latency (the wall time of ``ctrl.step``), the tick's lateness (how late it
started) and whether it ended after the next deadline (a miss).
Run three times: spinning with garbage collection as Python leaves it, spinning with
``gc.freeze()`` after the warm-up, and sleeping with it frozen. A short run under tracemalloc
says whether the step allocates.

    python scripts/realtime.py                 # 60 s each
    python scripts/realtime.py --duration 10
    python scripts/benchmark.py --realtime     # the same

Prints a table and one JSON line per run.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time
import tracemalloc
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from virtualarm_pin import VirtualArm, VirtualArmSystem, load_robot
from virtualarm_pin.law.obstacles import Obstacle

RATE = 1000.0  # [Hz]
SPIN = 2e-4  # [s]: the part of a period spun rather than slept
Q0 = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]


def panda_system(*, ball: bool = True) -> VirtualArmSystem:
    """erd:panda, an arm per joint and one on the hand, Q2, a ball off the hand's way (``ball``)."""
    robot = load_robot("erd:panda", tip="panda_hand")
    damping = [2.0, 2.0, 1.5, 1.5, 0.5, 0.3, 0.1]
    arms = [
        VirtualArm(name=j, at=f"joint:{j}", target="initial", stiffness=5.0, damping=damping)
        for j in robot.joint_names
    ]
    arms.append(
        VirtualArm(name="hand", at="panda_hand", target=[0.4, 0.3, 0.5], stiffness=100.0, damping=damping)
    )
    obstacles = [
        Obstacle.from_table(
            {"name": "ball", "shape": "sphere", "radius": 0.05, "position": [0.55, -0.25, 0.35]}, ""
        )
    ]
    return VirtualArmSystem.build(
        robot, arms, q0=Q0, potential="joint_displacement", obstacles=obstacles if ball else []
    )


def plant_step(
    model: pin.Model, data: pin.Data
) -> Callable[[np.ndarray, np.ndarray, np.ndarray, float], tuple]:
    """One semi-implicit Euler step of ABA: (q, v, tau, dt) -> (q, v)."""

    def step(q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        v = v + dt * pin.aba(model, data, q, v, tau)
        return pin.integrate(model, q, v * dt), v

    return step


def paced(
    system: VirtualArmSystem, duration: float, *, frozen: bool, sleep: bool = False, warmup: float = 1.0
) -> dict:
    """A paced loop of ``duration`` s after ``warmup`` s: rate, latencies [us], lateness, misses.

    ``sleep``: sleep until SPIN before each deadline (else spin the whole wait: on this VM a sleep
    overshoots by up to 0.6 ms at p99, and a core that slept comes back with cold caches).
    """
    ctrl = system.controller(backend="native")
    model = system.model
    plant = plant_step(model, model.createData())
    q, v = system.q0.copy(), np.zeros(model.nv)
    period = 1.0 / RATE
    for _ in range(int(warmup * RATE)):  # unpaced: the caches and the allocator warm
        q, v = plant(q, v, ctrl.step(q, v, period), period)
    gc.collect()
    if frozen:
        gc.freeze()
    ticks = int(duration * RATE)
    latency, lateness, ends = np.empty(ticks), np.empty(ticks), np.empty(ticks)
    start = time.perf_counter()
    for k in range(ticks):
        deadline = start + k * period
        wait = deadline - time.perf_counter() - SPIN
        if sleep and wait > 0:
            time.sleep(wait)
        while time.perf_counter() < deadline:
            pass
        began = time.perf_counter()
        tau = ctrl.step(q, v, period)
        done = time.perf_counter()
        q, v = plant(q, v, tau, period)
        ends[k] = time.perf_counter() - deadline
        latency[k], lateness[k] = done - began, began - deadline
    wall = time.perf_counter() - start
    if frozen:
        gc.unfreeze()
    us = latency * 1e6
    return {
        "gc": "frozen" if frozen else "on",
        "seconds": duration,
        "rate_hz": round(ticks / wall, 1),
        "latency_us": {p: round(float(np.percentile(us, p)), 1) for p in (50, 99, 99.9)}
        | {"max": round(float(us.max()), 1)},
        "late_start_us_p99": round(float(np.percentile(lateness * 1e6, 99)), 1),
        "misses": int(np.sum(ends > period)),
        "sleep": sleep,
    }


def allocation(system: VirtualArmSystem, steps: int = 5000) -> dict:
    """What ``ctrl.step`` allocates (tracemalloc over ``steps`` calls after a warm-up)."""
    ctrl = system.controller(backend="native")
    q, v = system.q0.copy(), np.zeros(system.model.nv)
    for _ in range(1000):
        ctrl.step(q, v, 1e-3)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    tracemalloc.reset_peak()
    base, _ = tracemalloc.get_traced_memory()
    for _ in range(steps):
        ctrl.step(q, v, 1e-3)
    current, peak = tracemalloc.get_traced_memory()
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    return {
        "steps": steps,
        "transient_bytes": peak - base,  # what one step holds while it runs (its returned arrays)
        "kept_bytes": current - base,  # what stays after the loop
        "grown_bytes_by_file": grown,
    }


def realtime_rows(duration: float) -> list[dict]:
    """Both paced runs and the allocation figures."""
    system = panda_system()
    rows = [paced(system, duration, frozen=f) for f in (False, True)]
    rows.append(paced(system, duration, frozen=True, sleep=True))
    rows.append({"allocation": allocation(system)})
    return rows


def print_rows(rows: list[dict]) -> None:
    """A table of the paced runs, the allocation line, then one JSON line each."""
    load = os.getloadavg()[0]
    print(f"nproc {os.cpu_count()}, load average {load:.2f}; 1 kHz paced, erd:panda 8 arms + a ball")
    head = f"{'gc':<8}{'wait':<7}{'s':>5}{'rate [Hz]':>11}"
    print(head + f"{'p50':>8}{'p99':>8}{'p99.9':>8}{'max':>9}{'misses':>8}  [us]")
    for row in rows:
        if "gc" in row:
            lat = row["latency_us"]
            wait = "sleep" if row["sleep"] else "spin"
            print(
                f"{row['gc']:<8}{wait:<7}{row['seconds']:>5g}{row['rate_hz']:>11.1f}"
                f"{lat[50]:>8.1f}{lat[99]:>8.1f}{lat[99.9]:>8.1f}{lat['max']:>9.1f}{row['misses']:>8d}"
            )
        else:
            a = row["allocation"]
            print(
                f"ctrl.step allocates: {a['transient_bytes']} bytes held while a step runs (its returned "
                f"arrays), {a['kept_bytes']} bytes kept after {a['steps']} steps"
            )
    for row in rows:
        print(json.dumps(row))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="[s] per paced run")
    args = parser.parse_args()
    print_rows(realtime_rows(args.duration))


if __name__ == "__main__":
    main()
