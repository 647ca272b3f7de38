"""Nothing lost to signals, full disks or unwritable folders: real processes, real limits."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from virtualarm_pin.cli import main
from virtualarm_pin.io.result import Result

SIMULATE = [sys.executable, "-m", "virtualarm_pin.cli", "simulate"]


def default_signals() -> None:
    """In the child: SIGINT and SIGTERM as a shell gives them, whatever the test runner inherited
    (a parent that ignores SIGINT, as nohup or a background job leaves it, passes that on)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def cpu_seconds(pid: int) -> float:
    """The CPU time [s] process ``pid`` has used (user + system), 0 once it is gone."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_for(condition, within: float, what: str) -> None:
    """Poll ``condition`` until it holds; fail naming ``what`` after ``within`` seconds."""
    deadline = time.monotonic() + within
    while not condition():
        assert time.monotonic() < deadline, f"waited {within:g} s for {what}"
        time.sleep(0.05)


def started(out) -> subprocess.Popen:
    """A long run (fig. 5(b) on the Python path: 15 s simulated, some 20 s of CPU time), well into
    its loop: its imports and build take under 1 s of CPU (0.75 s measured), so past 4 s of CPU it
    is inside the loop however loaded the machine is."""
    command = [*SIMULATE, "paper:fig5b", "--out", str(out), "--backend", "python", "--quiet"]
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_signals
    )
    wait_for(lambda: cpu_seconds(process.pid) > 4.0 or process.poll() is not None, 120, "the run's loop")
    assert process.poll() is None, process.communicate()
    return process


@pytest.mark.parametrize(
    ("number", "name"),
    [
        (signal.SIGINT, "SIGINT"),
        (signal.SIGTERM, "SIGTERM"),
        (signal.SIGHUP, "SIGHUP"),
        (signal.SIGUSR1, "SIGUSR1"),
    ],
)
def test_a_signal_saves_the_partial_run_in_one_line(tmp_path, number, name):
    """SIGHUP (a closed terminal) killed the run silently, exit 129, nothing saved."""
    out = tmp_path / "run.npz"
    process = started(out)
    process.send_signal(number)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 128 + number, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "interrupted at t =" in lines[0] and name in lines[0], stderr
    partial = Result.load(out)
    assert partial.meta["status"] == "interrupted" and 0 < partial.t[-1] < 15.0
    assert np.all(np.isfinite(partial.q))


@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_with_spawned_nodes_stops_every_node(tmp_path, number):
    """With --nodes spawn a SIGHUP left the nodes running as orphans, and their socket folder."""
    out = tmp_path / "run.npz"
    earlier = set(Path(tempfile.gettempdir()).glob("virtualarm-nodes-*"))
    command = [*SIMULATE, "paper:fig5b", "--out", str(out), "--nodes", "spawn", "--quiet"]
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_signals
    )
    try:
        nodes: list[str] = []

        def ten_nodes() -> bool:  # fig. 5(b): ten arms, ten nodes
            nodes[:] = children(process.pid)
            return len(nodes) == 10

        wait_for(ten_nodes, 60, "ten nodes")
        into_run(process, nodes)
        folders = set(Path(tempfile.gettempdir()).glob("virtualarm-nodes-*")) - earlier
        assert len(folders) == 1  # this run's
        process.send_signal(number)
        process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 128 + number
    assert not any(f.exists() for f in folders)  # the socket folders went with the run
    assert Result.load(out).meta["status"] == "interrupted"
    assert gone(nodes, 10.0), [pid for pid in nodes if os.path.exists(f"/proc/{pid}")]


def into_run(process: subprocess.Popen, nodes: list[str]) -> None:
    """Wait until the nodes have joined and the run goes on: every node past 1.5 s of CPU (its
    imports and build take under 1 s) and the plant past 3 s."""
    wait_for(
        lambda: all(cpu_seconds(int(pid)) > 1.5 for pid in nodes) and cpu_seconds(process.pid) > 3.0,
        120,
        "the nodes to join and the run to go on",
    )


def test_a_second_signal_waits_for_the_save(tmp_path, monkeypatch, capsys):
    """A second Ctrl-C during the save: a 30-line traceback (KeyboardInterrupt in os.fsync), no file."""
    import virtualarm_pin.io.atomic as atomic_module

    calls = []
    real = atomic_module.os.fsync

    def fsync_and_a_second_ctrl_c(fd):
        calls.append(fd)
        os.kill(os.getpid(), signal.SIGINT)  # arrives while the file is being written
        time.sleep(0.1)
        real(fd)

    monkeypatch.setattr(atomic_module.os, "fsync", fsync_and_a_second_ctrl_c)
    out = tmp_path / "run.npz"
    assert main(["simulate", "paper:fig3b", "--out", str(out), "--quiet"]) == 0
    assert calls and Result.load(out).t[-1] > 0
    assert "writing" in capsys.readouterr().err  # said, not obeyed


def test_an_html_replay_into_a_folder_that_cannot_be_written_is_refused_before_the_run(capsys):
    start = time.monotonic()
    assert (
        main(["simulate", "paper:fig3b", "--out", "/tmp/r.npz", "--html", "/proc/self/r.html", "--quiet"])
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--html: cannot write" in err[0]
    assert time.monotonic() - start < 5  # before, not after, the run


def test_a_plot_under_a_file_size_limit_leaves_the_earlier_one_whole(tmp_path):
    run, png = tmp_path / "run.npz", tmp_path / "run.png"
    assert main(["simulate", "paper:fig3b", "--out", str(run), "--quiet"]) == 0
    assert main(["plot", str(run), "--out", str(png)]) == 0
    before = png.read_bytes()

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (len(before) // 4, len(before) // 4))

    command = [sys.executable, "-m", "virtualarm_pin.cli", "plot", str(run), "--out", str(png)]
    quiet = {
        k: v for k, v in os.environ.items() if not k.startswith(("COV_CORE", "COVERAGE_PROCESS"))
    }  # no db
    done = subprocess.run(
        command, capture_output=True, text=True, preexec_fn=small_files, timeout=120, env=quiet
    )
    assert done.returncode != 0 and "Traceback" not in done.stderr, done.stderr
    assert png.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["run.npz", "run.png"]


def test_an_output_that_cannot_be_written_is_refused_before_the_run(capsys):
    start = time.monotonic()
    assert main(["simulate", "paper:fig3b", "--out", "/proc/self/run.npz", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out: cannot write '/proc/self/run.npz'" in err[0]
    assert time.monotonic() - start < 5  # before, not after, the run


def test_a_file_size_limit_leaves_the_earlier_result_whole(tmp_path):
    out = tmp_path / "run.npz"
    assert main(["simulate", "paper:fig3b", "--out", str(out), "--quiet"]) == 0
    before = out.read_bytes()
    limit = len(before) // 4  # far below what the run writes

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    command = [*SIMULATE, "paper:fig3b", "--out", str(out), "--quiet"]
    done = subprocess.run(command, capture_output=True, text=True, preexec_fn=small_files, timeout=120)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "File too large" in lines[0], done.stderr
    assert out.read_bytes() == before  # the valid result is still there, whole
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]  # and no part file is left


def children(pid: int) -> list[str]:
    return subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()


def gone(pids: list[str], within: float) -> bool:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        if not any(os.path.exists(f"/proc/{pid}") for pid in pids):
            return True
        time.sleep(0.2)
    return False


def test_nodes_end_by_themselves_when_their_plant_is_killed(tmp_path):
    from virtualarm_pin.distributed.node import PLANT_SILENCE

    command = [*SIMULATE, "paper:fig5b", "--out", str(tmp_path / "r.npz"), "--nodes", "spawn", "--quiet"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        nodes: list[str] = []

        def ten_nodes() -> bool:
            nodes[:] = children(process.pid)
            return len(nodes) == 10

        wait_for(ten_nodes, 60, "ten nodes")
        into_run(process, nodes)
    finally:
        process.kill()  # -9: no handler runs, nobody tells the nodes
        process.wait()
    try:
        assert gone(nodes, PLANT_SILENCE + 10.0)
    finally:
        for pid in nodes:
            if os.path.exists(f"/proc/{pid}"):
                os.kill(int(pid), signal.SIGKILL)


def test_the_replays_meshcat_server_ends_with_a_killed_replay(tmp_path):
    out = tmp_path / "r.npz"
    assert main(["simulate", "paper:fig3b", "--out", str(out), "--quiet"]) == 0
    command = [sys.executable, "-m", "virtualarm_pin.cli", "replay", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert "127.0.0.1" in process.stdout.readline()
        server = children(process.pid)
        assert len(server) == 1
    finally:
        process.kill()  # -9
        process.wait()
    try:
        assert gone(server, 5.0)
    finally:
        for pid in server:
            if os.path.exists(f"/proc/{pid}"):
                os.kill(int(pid), signal.SIGKILL)


def test_a_record_larger_than_the_machines_memory_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    import virtualarm_pin.io.record as record
    from virtualarm_pin.scenario import Scenario

    monkeypatch.setattr(record, "available_memory", lambda: 8 << 30)  # 8 GB free, on any machine

    scenario = tmp_path / "long.toml"
    data = Scenario.load("paper:fig5b").data
    data["sim"] = {"duration": 400.0, "dt": 1e-5}  # 4e7 samples of ten arms: tens of GB
    scenario.write_text(Scenario.from_dict(data).to_toml())
    start = time.monotonic()
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "r.npz"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the record would take" in err[0] and "raise record_every" in err[0]
    assert time.monotonic() - start < 30


def test_a_damaged_result_file_is_one_line(tmp_path, capsys, monkeypatch):
    import json

    import virtualarm_pin.io.result as result_module

    good = tmp_path / "good.npz"
    assert main(["simulate", "paper:fig3b", "--out", str(good), "--quiet"]) == 0
    content = dict(np.load(good))
    cases = {
        "meta.npz": {**content, "meta": np.array("{not json")},
        "shape.npz": {**content, "q": content["q"][:-3]},
    }
    for name, arrays in cases.items():
        np.savez(tmp_path / name, **arrays)
        assert main(["replay", str(tmp_path / name), "--html", str(tmp_path / "x.html")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and name in err[0], err
    np.savez(tmp_path / "junk.npz", **content, junk=np.zeros(2_000_000))  # 16 MB nobody reads
    assert "junk" not in Result.load(tmp_path / "junk.npz").arrays
    monkeypatch.setattr(result_module, "MAX_MEMBER", 1000)
    with pytest.raises(
        result_module.ResultFileError, match=r"member '[a-zA-Z_]+' holds .* GB, more than can be read"
    ):
        Result.load(good)
    assert json.loads(str(content["meta"]))["status"] == "ok"


def test_running_out_of_memory_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    import virtualarm_pin.sim.simulation as simulation

    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(simulation, "Recorder", no_memory)
    assert main(["simulate", "paper:fig3b", "--out", str(tmp_path / "r.npz"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "out of memory" in err[0]


def test_a_node_ends_in_one_line_on_ctrl_c():
    """`virtualarm node` on Ctrl-C: a 20-line traceback before."""
    import zmq

    from virtualarm_pin.net import free_port

    endpoint = f"tcp://127.0.0.1:{free_port()}"
    router = zmq.Context.instance().socket(zmq.ROUTER)  # a plant that never welcomes: it hears hellos
    router.setsockopt(zmq.LINGER, 0)
    router.bind(endpoint)
    command = [sys.executable, "-m", "virtualarm_pin.cli", "node", "paper:fig3a", "--arm", "end"]
    process = subprocess.Popen(
        [*command, "--connect", endpoint, "--insecure"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_signals,
    )
    try:
        assert router.poll(60_000), "no hello"  # the node is up, saying hello
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=30)
    finally:
        router.close()
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130
    assert stderr.strip().splitlines() == ["node end: stopped (interrupted)"], stderr
