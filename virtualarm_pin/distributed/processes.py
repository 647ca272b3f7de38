"""Node processes: start one per arm, stop them all, and a whole run with them."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import tempfile

import numpy as np

from virtualarm_pin.distributed.plant import DEADLINE, Plant
from virtualarm_pin.distributed.transport import UNIX
from virtualarm_pin.exceptions import NameNotFound, ParameterError
from virtualarm_pin.net import free_port
from virtualarm_pin.system import VirtualArmSystem


def spawn_nodes(source: str, names: list[str], endpoint: str) -> dict[str, subprocess.Popen]:
    """Start one ``virtualarm node`` process per arm on ``endpoint``."""
    return {
        name: subprocess.Popen(
            [
                sys.executable,
                "-m",
                "virtualarm_pin.cli",
                "node",
                source,
                "--arm",
                name,
                "--connect",
                endpoint,
            ],
            stdout=subprocess.DEVNULL,
        )
        for name in names
    }


def stop_processes(processes: dict[str, subprocess.Popen]) -> None:
    """End the node processes and wait for them."""
    for process in processes.values():
        if process.poll() is None:
            process.terminate()
    for process in processes.values():
        try:
            process.wait(timeout=5)
        except Exception:
            process.kill()
            process.wait()


def _ended(processes: dict[str, subprocess.Popen], plant: Plant) -> str | None:
    """Why waiting for the nodes is pointless: a spawned node that ended before it joined."""
    for (name, process), joined in zip(
        processes.items(), (plant.joined[plant.names.index(n)] for n in processes)
    ):
        if not joined and process.poll() is not None:
            return (
                f"the node process for arm {name!r} ended with status {process.returncode} before it "
                "joined (its own error is above)"
            )
    return None


def run_distributed(
    scenario,
    system: VirtualArmSystem,
    *,
    spawn: bool = True,
    endpoint: str | None = None,
    kills: dict[str, float] | None = None,
    deadline: float = DEADLINE,
    join_timeout: float = 60.0,
    progress=None,
):
    """Simulate ``scenario`` with every subsystem in a node process; return the Result.

    Args:
        scenario: the scenario (nodes load it from ``scenario.source``).
        system: its system, built by the plant.
        spawn: start the nodes here (on 127.0.0.1); otherwise wait for nodes started by hand.
        endpoint: where the plant binds; default, for spawned nodes, Unix datagram sockets in a
            private folder (``unix://``: the fastest on one machine), else a free TCP port on
            127.0.0.1.
        kills: arm name -> simulated time [s] at which that node's process is killed.
        deadline: how long a step waits for the nodes [s].
        join_timeout: how long to wait for every arm to have a node [s].
        progress: as for ``simulate``.

    Raises:
        NodesLost: no node left (its ``result`` keeps the run up to then).

    """
    names = [a.name for a in system.resolved]
    moving = [a.name for a in system.resolved if a.moving]
    if moving:
        raise ParameterError(
            "--nodes", f"subsystem nodes do not follow moving targets yet (arm {moving[0]!r})"
        )
    kills = dict(kills or {})
    for name in kills:
        if name not in names:
            raise NameNotFound("arm", name, names, where="--kill")
    folder = None
    if endpoint is None and spawn and hasattr(socket, "AF_UNIX"):
        folder = tempfile.mkdtemp(prefix="virtualarm-nodes-")  # mode 0700: this user's only
        endpoint = f"{UNIX}{folder}"
    plant = Plant(system, endpoint or f"tcp://127.0.0.1:{free_port()}", deadline=deadline)
    processes = spawn_nodes(scenario.source, names, plant.endpoint) if spawn else {}
    try:
        plant.wait_for_nodes(join_timeout, give_up=lambda: _ended(processes, plant))

        def source(step: int, t: float, q: np.ndarray, v: np.ndarray, lam: float):
            for name in [n for n, at in kills.items() if t >= at - 1e-12]:
                process = processes.get(name)
                if process is not None and process.poll() is None:
                    process.kill()
                    process.wait()
                del kills[name]
            tau, delta = plant.step(step, q, v, lam)
            return tau, delta, plant.alive.copy()

        return scenario.run(system=system, progress=progress, torques=source)
    finally:
        plant.close()
        stop_processes(processes)
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
