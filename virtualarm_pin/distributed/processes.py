"""Node processes: start one per arm, stop them all, and a whole run with them."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from virtualarm_pin.distributed.keys import load_keys, write_keys
from virtualarm_pin.distributed.plant import DEADLINE, Plant
from virtualarm_pin.distributed.transport import UNIX
from virtualarm_pin.exceptions import NameNotFound, ParameterError
from virtualarm_pin.net import free_port
from virtualarm_pin.system import VirtualArmSystem


def spawn_nodes(
    source: str, names: list[str], endpoint: str, keys: str | Path | None = None, *, insecure: bool = False
) -> dict[str, subprocess.Popen]:
    """Start one ``virtualarm node`` process per arm on ``endpoint`` (with the key set in ``keys``)."""
    command = [sys.executable, "-m", "virtualarm_pin.cli", "node", source, "--connect", endpoint]
    if keys is not None:
        command += ["--keys", str(keys)]
    if insecure:
        command.append("--insecure")
    return {name: subprocess.Popen([*command, "--arm", name], stdout=subprocess.DEVNULL) for name in names}


def open_tcp(endpoint: str, keys: object, insecure: bool, where: str) -> bool:
    """Whether a TCP endpoint runs open (``insecure``); refuse one without keys otherwise.

    Raises:
        ParameterError: ``tcp://`` with neither keys nor ``insecure``.

    """
    if not endpoint.startswith("tcp://") or keys is not None:
        return False
    if not insecure:
        raise ParameterError(
            where,
            f"{endpoint}: nodes over TCP need a key set (virtualarm keys DIR, then --keys DIR on the "
            "plant and every node), or --insecure to let anyone who reaches the port join",
        )
    return True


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


def ended_early(processes: dict[str, subprocess.Popen], plant: Plant) -> str | None:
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


#: The longest step deadline [s]: a step that waits longer for its nodes stops a run in all but name.
MAX_DEADLINE = 60.0
#: The endpoints a plant binds and a node connects to, in words.
ENDPOINTS = "tcp://HOST:PORT (an IPv4 address or a name; PORT 1-65535) or unix:///FOLDER"


def checked_endpoint(endpoint: str, where: str) -> str:
    """``endpoint`` where it is one of ENDPOINTS (ParameterError naming what is allowed otherwise)."""
    if endpoint.startswith(UNIX) and len(endpoint) > len(UNIX):
        return endpoint
    host, sep, port = (
        endpoint[len("tcp://") :].rpartition(":") if endpoint.startswith("tcp://") else ("", "", "")
    )
    if sep and host and "[" not in host and ":" not in host and port.isdigit() and 1 <= int(port) <= 65535:
        return endpoint
    raise ParameterError(where, f"{endpoint!r} is no endpoint of ours: give {ENDPOINTS}")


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
    keys: str | Path | None = None,
    insecure: bool = False,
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
        keys: the key set folder for TCP (:mod:`.keys`); spawned nodes bound to TCP get one made
            for the run.
        insecure: let TCP nodes join without keys (the result's meta then says ``nodes_open``).

    Raises:
        NodesLost: no node left (its ``result`` keeps the run up to then).
        ParameterError: TCP nodes with neither keys nor ``insecure``.

    """
    names = [a.name for a in system.resolved]
    moving = [(a.name, t.moving_reason) for a in system.resolved for t in a.terms if t.moving]
    if moving:
        raise ParameterError(
            "--nodes", f"subsystem nodes run no energy tank yet, and on arm {moving[0][0]!r} {moving[0][1]}"
        )
    kills = dict(kills or {})
    for name, at in kills.items():
        if name not in names:
            raise NameNotFound("arm", name, names, where="--kill")
        if not (np.isfinite(at) and at >= 0):
            raise ParameterError("--kill", f"{name}@{at:g}: the time must be a finite number >= 0 [s]")
    if not (np.isfinite(deadline) and 0 < deadline <= MAX_DEADLINE):
        raise ParameterError("--deadline", f"must be in (0, {MAX_DEADLINE:g}] [s], got {deadline:g}")
    if endpoint is not None:
        checked_endpoint(endpoint, "--bind")
    folder = None
    if endpoint is None and spawn and hasattr(socket, "AF_UNIX"):
        folder = tempfile.mkdtemp(prefix="virtualarm-nodes-")  # mode 0700: this user's only
        endpoint = f"{UNIX}{folder}"
    endpoint = endpoint or f"tcp://127.0.0.1:{free_port()}"
    if spawn and keys is None and not insecure and endpoint.startswith("tcp://"):
        folder = tempfile.mkdtemp(prefix="virtualarm-keys-")  # a key set for this run's nodes
        write_keys(folder, names)  # a pair per arm: one node's key serves no other arm
        keys = folder
    is_open = open_tcp(endpoint, keys, insecure, "--bind")
    key_set = load_keys(keys, "plant") if keys is not None else None
    plant = Plant(system, endpoint, deadline=deadline, keys=key_set)
    processes = spawn_nodes(scenario.source, names, plant.endpoint, keys, insecure=is_open) if spawn else {}
    try:
        plant.wait_for_nodes(join_timeout, give_up=lambda: ended_early(processes, plant))

        def source(step: int, t: float, q: np.ndarray, v: np.ndarray, lam: float, law: tuple):
            for name in [n for n, at in kills.items() if t >= at - 1e-12]:
                process = processes.get(name)
                if process is not None and process.poll() is None:
                    process.kill()
                    process.wait()
                del kills[name]
            tau, delta = plant.step(step, q, v, lam, law=law)
            return tau, delta, plant.alive.copy()

        meta: dict[str, object] = {"node_faults": plant.faults, "node_refusals": plant.refusals}  # as it runs
        if is_open:
            meta["nodes_open"] = True
        return scenario.run(system=system, progress=progress, torques=source, meta=meta)
    finally:
        plant.close()
        stop_processes(processes)
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
