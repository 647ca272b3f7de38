"""Browser replay: the exported HTML and the live server, opened in headless Chromium."""

from __future__ import annotations

import base64
import io
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from virtualarm_pin.cli import main
from virtualarm_pin.io.result import Result
from virtualarm_pin.net import free_port
from virtualarm_pin.scenario import Scenario
from virtualarm_pin.viz.replay import export_html, replay_fps


def short_run(name: str, **sim) -> Result:
    scenario = Scenario.load(f"paper:{name}")
    data = scenario.data
    data["sim"] = {**data.get("sim", {}), **sim}
    return Scenario.from_dict(data, source=name).run()


PANDA = {
    "robot": {"urdf": "erd:panda", "tip": "panda_hand"},
    "initial": {"q": [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]},
    "arms": [
        {
            "name": "elbow",
            "at": "joint:panda_joint4",
            "target": "initial",
            "stiffness": 20.0,
            "damping": [2.0, 2.0, 1.5, 1.5, 0.5, 0.3, 0.1],
        },
        {
            "name": "hand",
            "at": "panda_hand",
            "target": [0.45, 0.25, 0.45],
            "stiffness": 100.0,
            "damping": [6.0, 6.0, 4.0, 4.0, 1.5, 0.8, 0.3],
            "orientation": [1.0, 0.0, 0.0, 0.0],  # the hand pointing down
            "rotational_stiffness": 10.0,
        },
    ],
    "sim": {"duration": 1.0, "dt": 0.001},
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("replay")
    out = {}
    for label, result in (
        ("planar", short_run("fig5b", duration=1.0, record_every=5)),
        ("panda", Scenario.from_dict(PANDA, source="panda").run()),
    ):
        npz = result.save(folder / f"{label}.npz")
        out[label] = (Result.load(npz), export_html(result, folder / f"{label}.html"), npz)
    return out


def open_page(browser, url: str):
    page = browser.new_page(viewport={"width": 640, "height": 480})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("() => typeof viewer !== 'undefined' && viewer.animator.duration > 0")
    return page, errors


SCENE = """() => {
    const find = (path) => viewer.scene_tree.find(path);
    const visuals = find(["meshcat", "robot", "visuals"]);
    const robot = Object.entries(visuals.children).map(([name, node]) => {
        let meshes = 0;
        node.object.traverse((o) => { if (o.isMesh) meshes += 1; });
        return [name, meshes];
    });
    return {
        robot: robot,
        markers: Object.keys(find(["meshcat", "markers"]).children).length,
        targets: Object.keys(find(["meshcat", "targets"]).children).length,
        path: find(["meshcat", "path"]).object !== null,
        base: find(["meshcat", "base_frame"]).object !== null,
        triads: Object.keys(find(["meshcat", "triads"]).children).length,
        target_triads: Object.keys(find(["meshcat", "target_triads"]).children).length,
        duration: viewer.animator.duration,
    };
}"""


def image(page) -> np.ndarray:
    import matplotlib.image as mpimg

    data = page.evaluate("() => viewer.capture_image()")
    return mpimg.imread(io.BytesIO(base64.b64decode(data.split(",", 1)[1])), format="png")


@pytest.mark.parametrize("label", ["planar", "panda"])
def test_exported_html_replays_the_run(browser, runs, label):
    result, html, _ = runs[label]
    page, errors = open_page(browser, html.as_uri())
    scene = page.evaluate(SCENE)
    n = len(result.arm_names)
    assert errors == []
    assert len(scene["robot"]) >= (4 if label == "planar" else 8)
    assert all(meshes > 0 for _, meshes in scene["robot"]), scene["robot"]
    assert scene["markers"] == n and scene["targets"] == n and scene["path"] and scene["base"]
    assert abs(scene["duration"] - result.t[-1]) <= 1.0 / replay_fps(result.t) + 1e-9
    oriented = 1 if label == "panda" else 0  # the hand has a target orientation
    assert scene["triads"] == scene["target_triads"] == oriented
    # the robot is really drawn: hiding it changes the rendered image
    page.evaluate(f"() => {{ viewer.animator.pause(); viewer.animator.seek({result.t[-1] / 2}); }}")
    with_robot = image(page)
    page.evaluate("() => viewer.set_property(['meshcat', 'robot'], 'visible', false)")
    without_robot = image(page)
    changed = np.any(np.abs(with_robot - without_robot) > 0.05, axis=2)
    assert changed.mean() > 1e-3, changed.mean()  # a thin planar arm covers about 1 % of it
    # the end-effector marker ends where the result says the end-effector ends
    page.evaluate(f"() => viewer.animator.seek({result.t[-1]})")
    marker = page.evaluate(
        f"() => viewer.scene_tree.find(['meshcat', 'markers', '{result.actual}']).object.position.toArray()"
    )
    assert np.linalg.norm(np.array(marker) - result.X[-1, result.actual]) < 1e-3
    if oriented:  # the target triad carries the target orientation
        quaternion = page.evaluate(
            "() => viewer.scene_tree.find(['meshcat', 'target_triads', '1']).object.quaternion.toArray()"
        )
        assert np.allclose(np.abs(quaternion), np.abs(result.R_target[-1, 1]), atol=1e-6)
    page.close()


def test_sizes_and_self_containment(runs):
    planar, panda = runs["planar"][1], runs["panda"][1]
    assert planar.stat().st_size < 5e6
    assert panda.stat().st_size < 40e6
    text = planar.read_text()
    assert "http://" not in text.split("<script>", 1)[0] and "src=" not in text.split("<body>", 1)[1][:200]


def port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.5)
        return sock.connect_ex(("127.0.0.1", port)) == 0


def start_replay(npz, port: int, **popen) -> subprocess.Popen:
    """`virtualarm replay RUN.npz --port PORT` in the background, as a user starts it."""
    command = [sys.executable, "-m", "virtualarm_pin.cli", "replay", str(npz), "--port", str(port)]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def test_live_server_serves_the_same_scene_and_stops(browser, runs):
    result, _, npz = runs["planar"]
    port = free_port()
    proc = start_replay(npz, port)
    try:
        line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/static/" in line, line + proc.stderr.read()
        page, errors = open_page(browser, f"http://127.0.0.1:{port}/static/")
        scene = page.evaluate(SCENE)
        assert errors == [] and scene["markers"] == len(result.arm_names)
        assert abs(scene["duration"] - result.t[-1]) <= 1.0 / replay_fps(result.t) + 1e-9
        page.close()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
    assert closed_within(port, 10.0)
    leftover = subprocess.run(
        ["pgrep", "-f", f"meshcat_server --zmq-port [0-9]+ --web-port {port}"], capture_output=True, text=True
    ).stdout
    assert leftover.strip() == ""


def closed_within(port: int, seconds: float) -> bool:
    """Whether nothing listens on ``port`` any more within ``seconds`` [s] (polled)."""
    deadline = time.monotonic() + seconds
    while port_open(port):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_ctrl_c_stops_a_replay_started_with_sigint_ignored(runs):
    """As a background job of a script or under nohup: SIGINT ignored when it starts."""
    _, _, npz = runs["planar"]
    port = free_port()
    proc = start_replay(npz, port, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert "127.0.0.1" in proc.stdout.readline()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:  # SIGTERM: the replay stops its Meshcat server too
            proc.terminate()
            proc.wait(timeout=20)
    assert closed_within(port, 10.0)


def test_terminate_also_stops_the_server(runs):
    _, _, npz = runs["planar"]
    port = free_port()
    proc = start_replay(npz, port)
    assert "127.0.0.1" in proc.stdout.readline()
    proc.terminate()
    proc.wait(timeout=20)
    assert closed_within(port, 10.0)


def test_missing_or_corrupt_result(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "none.npz"), "--html", str(tmp_path / "x.html")]) == 2
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"\x00garbage")
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "does not exist" in err[0] and "not a readable .npz" in err[1]


NEAR = """(name) => {
    const node = viewer.scene_tree.find(["meshcat", "near", name]);
    return node.object.visible;
}"""


def test_the_replay_draws_the_obstacles_and_tints_the_bodies_near_them(browser, tmp_path):
    data = Scenario.load("examples/panda_obstacle.toml").data
    data["sim"] = {"duration": 2.0, "dt": 0.001, "record_every": 5}
    result = Scenario.from_dict(data, source="obstacle").run()
    html = export_html(result, tmp_path / "obstacle.html")
    page, errors = open_page(browser, html.as_uri())
    assert errors == []
    ball = "viewer.scene_tree.find(['meshcat', 'obstacles', 'ball', '<object>']).object"
    radius = page.evaluate(f"() => {ball}.geometry.parameters.radius")
    assert radius == pytest.approx(0.05)
    position = page.evaluate(
        "() => viewer.scene_tree.find(['meshcat', 'obstacles', 'ball']).object.position.toArray()"
    )
    assert np.allclose(position, data["obstacles"][0]["position"])
    # the controls open (play, pause, the time slider), the ball in the camera's view
    assert page.evaluate("() => !viewer.gui.closed && !viewer.animator.folder.closed")
    seen = page.evaluate(
        """() => {
        viewer.camera.updateMatrixWorld();
        const o = viewer.scene_tree.find(['meshcat', 'obstacles', 'ball']).object;
        const v = o.getWorldPosition(o.position.clone()).project(viewer.camera);
        return [v.x, v.y, v.z];
    }"""
    )
    assert all(-1 < c < 1 for c in seen), seen
    # which bodies are tinted, by our own distances at the closest sample and at the end
    import pinocchio as pin

    from virtualarm_pin.law.obstacles import Avoidance, AvoidanceConfig, Obstacle
    from virtualarm_pin.law.shapes import body_of

    robot = result.robot()
    bodies = [b for g in robot.collision_model.geometryObjects if (b := body_of(g)) is not None and b.joint]
    table = dict(data["obstacles"][0])
    avoidance = Avoidance([Obstacle.from_table(table, "ball")], bodies, AvoidanceConfig(**data["avoidance"]))
    closest = int(np.argmin(result.clearance))
    model_data = robot.model.createData()
    for k in (closest, len(result.t) - 1):
        pin.forwardKinematics(robot.model, model_data, robot.to_q(result.q[k]))
        near = {b.name for i, b in enumerate(bodies) if avoidance.body_clearance(model_data, i) < 0.07}
        page.evaluate(f"() => {{ viewer.animator.pause(); viewer.animator.seek({result.t[k]}); }}")
        shown = {b.name for b in bodies if page.evaluate(NEAR, b.name)}
        assert shown == near, (result.t[k], shown, near)
        assert (k == closest) == bool(near)  # something is near at the closest sample, nothing at the end
    page.close()


def test_a_long_run_replays_at_fewer_frames_a_second():
    """A 90 s recording's HTML replay was 101 MB and took 152 s to write (2,700 frames)."""
    from virtualarm_pin.viz.replay import FPS, MAX_FRAMES, frame_samples

    assert replay_fps(np.linspace(0.0, 10.0, 10_001)) == FPS
    t = np.linspace(0.0, 90.0, 90_001)
    fps = replay_fps(t)
    assert fps == 5 and len(frame_samples(t, fps)) <= MAX_FRAMES + 1
    assert np.all(np.diff(t[frame_samples(t, fps)]) == pytest.approx(1.0 / fps))
