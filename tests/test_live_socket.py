"""The live page's socket (issue 37, item 1), through raw websocket clients with forged headers.

A probe found that any local process, or any web page the user opened, could drive the robot
(no credential, no Origin check), that one malformed transform update killed the page's
snapshot thread and then froze the loop on its pipe (time stopped at 3.52 s, every page still
said "running"), and that a target at (1e6, 0, 0) ended the session with exit 0 and its
recording lost. Each of those is tried here as the attacker did it.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time

import msgspec
import numpy as np
import pytest

from virtualarm_pin.io.result import Result
from virtualarm_pin.live.outbox import Outbox
from virtualarm_pin.scenario import Scenario

if os.environ.get("CI"):  # CI installs the extra: these tests must run there
    import viser
else:
    viser = pytest.importorskip("viser", reason='the live tests need viser: pip install ".[live]"')
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from virtualarm_pin.live.session import LiveSession

pytestmark = pytest.mark.slow  # a live session each: a process and a server


@pytest.fixture
def session():
    with LiveSession(
        Scenario.load("paper:fig3a"), spin=False, fps=20, geometry="collision", announce=lambda line: None
    ) as live:
        yield live


def opened(session: LiveSession, query: str = "", **headers) -> str:
    """What a raw client gets: "open", or the HTTP status the server refused it with."""
    try:
        with connect(
            f"ws://127.0.0.1:{session.page.port}/{query}",
            subprotocols=[f"viser-v{viser.__version__}"],
            open_timeout=10,
            **headers,
        ):
            return "open"
    except InvalidStatus as exc:
        return str(exc.response.status_code)


def test_the_socket_needs_the_token_and_the_pages_own_origin(session):
    token = session.page.guard.token
    assert session.url.endswith(f"/?token={token}")
    assert opened(session) == "403"  # a local process, keyless
    assert opened(session, "?token=guess") == "403"
    assert opened(session, f"?token={token}", origin="http://evil.example") == "403"  # another site's page
    assert opened(session, f"?token={token}", origin="null") == "403"
    cookie = f"{session.page.guard.cookie}={token}"
    assert opened(session, additional_headers={"Cookie": cookie}) == "open"  # the page's browser
    assert opened(session, f"?token={token}", origin=f"http://127.0.0.1:{session.page.port}") == "open"
    assert opened(session, f"?token={token}") == "open"  # a script holding the token
    refused = session.page.guard.refused
    assert refused["no token"] == 1 and refused["a wrong token"] == 1 and len(refused) == 4, refused


def move(client, name: str, position: list) -> None:
    """Drag a target's handle to ``position`` as viser's client does (start, update, end)."""
    path = f"/targets/{name}"
    for message in (
        {"type": "TransformControlsDragStartMessage", "name": path, "owner": ""},
        {
            "type": "TransformControlsUpdateMessage",
            "name": path,
            "wxyz": [1.0, 0, 0, 0],
            "position": position,
            "owner": "",
        },
        {"type": "TransformControlsDragEndMessage", "name": path, "owner": ""},
    ):
        client.send(msgspec.msgpack.encode(message))


def test_a_malformed_or_far_move_is_refused_or_bounded_and_the_loop_runs_on(session, tmp_path):
    (name,) = session.page.handles
    session.send(("record", str(tmp_path / "during.npz")))
    with connect(
        f"ws://127.0.0.1:{session.page.port}/?token={session.page.guard.token}",
        subprotocols=[f"viser-v{viser.__version__}"],
    ) as client:
        time.sleep(0.5)
        with pytest.warns(UserWarning, match="does not match annotation"):  # viser's own word on it
            move(client, name, [0.3, 0.3])
            assert session.wait_for(lambda: any("malformed" in m for m in session.page.messages), 10)
        t = session.last["t"]
        assert session.wait_for(lambda: session.last["t"] > t + 0.5, 10), "the loop stopped"
        assert session._reader.is_alive() and session.failure is None
        np.testing.assert_allclose(session.page.handles[name].position, session.last["targets"][0], atol=1e-6)
        move(client, name, [1e6, 0.0, 0.0])
        assert session.wait_for(lambda: any("moved to its reach" in m for m in session.page.messages), 10)
        t = session.last["t"]
        assert session.wait_for(lambda: session.last["t"] > t + 0.5, 10)
    session.send(("record", None))
    assert session.wait_for(lambda: bool(session.recorded), 30), session.errors
    result = Result.load(session.recorded[-1])
    assert np.all(np.isfinite(result.arrays["q"])) and result.t[-1] > 1.0


def test_a_failure_of_the_page_ends_the_session_with_its_recording_written(session, tmp_path, monkeypatch):
    session.send(("record", str(tmp_path / "cut.npz")))
    assert session.wait_for(lambda: session.last.get("recording") is not None, 10)

    def broken(snapshot):
        raise RuntimeError("a bug of the page's")

    monkeypatch.setattr(session.page, "show", broken)
    session.serve(120)  # returns once the page failed
    assert session.failure == "the page failed: RuntimeError: a bug of the page's"
    session.stop()
    assert session.recorded == [tmp_path / "cut.npz"]
    assert Result.load(tmp_path / "cut.npz").t[-1] > 0


def test_stopping_writes_the_recording_in_progress(session, tmp_path):
    """Ctrl-C, a terminate and a closed terminal all end in ``stop``: the recording is written."""
    session.send(("record", str(tmp_path / "stopped.npz")))
    assert session.wait_for(lambda: (session.last.get("recording") or 0) > 100, 20)
    session.stop()
    assert session.recorded == [tmp_path / "stopped.npz"]
    recorded = Result.load(tmp_path / "stopped.npz")
    assert len(recorded.t) > 100
    # 100 samples a second (a 90 s session at 1 kHz was 91.7 MB); H still watched at every step
    assert recorded.meta["record_every"] == 10 and np.allclose(np.diff(recorded.t), 0.01)


def test_the_outbox_never_waits_for_a_reader():
    """A page that stops reading: the loop's snapshots are dropped, its other messages kept."""
    reading, writing = multiprocessing.Pipe(duplex=False)
    outbox = Outbox(writing)

    def loop() -> None:
        for k in range(20000):  # about 8 MB of snapshots: far beyond what the pipe holds
            outbox.state({"t": k, "q": np.zeros(50)})
        outbox.send(("recorded", "x.npz", "line"))

    stepping = threading.Thread(target=loop)
    stepping.start()
    stepping.join(120)
    assert not stepping.is_alive()  # it never waited (a pipe's send would have, forever)
    assert outbox.dropped > 19000
    received = []
    while reading.poll(2):
        received.append(reading.recv())
    kinds = [m[0] for m in received]
    assert kinds.count("recorded") == 1 and kinds.count("state") < 500  # what the pipe's 64 kB held
    assert [m[1]["t"] for m in received if m[0] == "state"][-1] == 19999  # the newest is drawn


def test_the_handles_are_labelled_on_top_and_a_ball_only_moves(tmp_path):
    """The ball's handle showed rotation rings (its first drag only turned it) and no handle had a name."""
    data = Scenario.load("paper:fig3a").data
    data["obstacles"] = [{"name": "ball", "shape": "sphere", "radius": 0.1, "position": [1.5, 1.5, 0.0]}]
    data["avoidance"] = {"distance": 0.1}
    path = tmp_path / "ball.toml"
    path.write_text(Scenario.from_dict(data).to_toml())
    with LiveSession(
        Scenario.load(path), spin=False, fps=5, geometry="collision", announce=lambda _: None
    ) as live:
        ball, end = live.page.obstacles["ball"], live.page.handles["end"]
        assert ball.disable_rotations and not ball.depth_test and not end.depth_test
        labels = {
            n: h.text for n, h in live.page.server.scene._handle_from_node_name.items() if hasattr(h, "text")
        }
        assert labels.get("/targets/end/label") == "end" and labels.get("/obstacles/ball/label") == "ball"


def test_missed_deadlines_are_a_warning_with_their_reason():
    """ "missed 594,653" stood beside "rate 1000 Hz" with no word on it."""
    from virtualarm_pin.live.page import LivePage

    figures = {"rate_hz": 1000.0, "p50_us": 40.0, "p99_us": 90.0, "p999_us": 300.0, "max_us": 2000.0,
               "misses": 600, "slips": 0, "ticks": 10_000, "speed": 1.0, "dt_us": 1000.0}  # fmt: skip
    text = LivePage._figures(figures)
    assert "**6% of the steps ended after the next was due (dt = 1000 µs): the machine is busy" in text
    assert "step itself takes longer" in LivePage._figures(figures | {"p99_us": 1500.0})
    assert "**" not in LivePage._figures(figures | {"misses": 50})  # 0.5%: no warning
