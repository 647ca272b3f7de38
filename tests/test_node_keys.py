"""Nodes over TCP let in only who holds an authorized key (CURVE); rogue clients on loopback.

Every rogue here is a thread in the test process that talks ZeroMQ to the plant's port, as any
local user could; every node process and socket is stopped at the end.
"""

from __future__ import annotations

import os
import stat
import threading

import numpy as np
import pytest
import zmq
import zmq.auth
from test_nodes import scenario

from virtualarm_pin.cli import main
from virtualarm_pin.distributed import Plant, run_distributed, spawn_nodes, stop_processes
from virtualarm_pin.distributed.keys import load_keys, write_keys
from virtualarm_pin.distributed.protocol import ANSWER, HELLO
from virtualarm_pin.net import free_port


class Rogue(threading.Thread):
    """A client of the plant's ROUTER named ``name``: says hello and sends forged answers (tau = 30)
    or one huge frame, until told to stop; records whatever the plant sends it."""

    def __init__(
        self, endpoint: str, name: str, *, curve: tuple[bytes, bytes, bytes] | None = None, huge: int = 0
    ):
        super().__init__(daemon=True)
        self.endpoint, self.name, self.curve, self.huge = endpoint, name, curve, huge
        self.heard: list[list[bytes]] = []
        self.done = threading.Event()

    def run(self) -> None:
        socket = zmq.Context.instance().socket(zmq.DEALER)
        socket.setsockopt(zmq.LINGER, 0)
        socket.setsockopt(zmq.IDENTITY, self.name.encode())
        if self.curve is not None:
            socket.curve_publickey, socket.curve_secretkey, socket.curve_serverkey = self.curve
        socket.connect(self.endpoint)
        forged = ANSWER.pack(b"\0" * 8, 0, 0) + np.full(6, 30.0).tobytes()
        try:
            while not self.done.is_set():
                socket.send_multipart([HELLO, self.name.encode()])
                socket.send(b"\0" * self.huge if self.huge else forged)
                while socket.poll(5):
                    self.heard.append(socket.recv_multipart())
        finally:
            socket.close()


def run_with(tmp_path, rogues, *, early: bool = True, **plant):
    """The 2-arm planar3 scenario with external nodes (started here) and ``rogues`` at the port,
    from before the nodes join (``early``) or once the run is going (every arm served)."""
    s = scenario(tmp_path, duration=1.0)
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    keys, insecure = plant.get("keys"), plant.get("insecure", False)
    nodes = spawn_nodes(str(s.source), ["elbow", "end"], endpoint, keys, insecure=insecure)

    def start(*_: float) -> None:
        for rogue in rogues:
            if not rogue.is_alive() and not rogue.done.is_set():
                rogue.endpoint = endpoint
                rogue.start()

    if early:
        start()
    try:
        result = run_distributed(s, s.build(), spawn=False, endpoint=endpoint, progress=start, **plant)
    finally:
        for rogue in rogues:
            rogue.done.set()
            rogue.join(timeout=5)
        stop_processes(nodes)
    return result, s.run()


def test_a_key_set_is_the_owners_only_and_never_overwritten(tmp_path, capsys):
    folder = tmp_path / "keys"
    assert main(["keys", str(folder)]) == 0
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700
    for name in ("plant.key_secret", "node.key_secret"):
        assert stat.S_IMODE(os.stat(folder / name).st_mode) == 0o600
    assert (folder / "authorized" / "node.key").is_file()
    assert main(["keys", str(folder)]) == 2
    assert "holds a key set already" in capsys.readouterr().err.strip().splitlines()[-1]
    os.chmod(folder / "node.key_secret", 0o644)
    with pytest.raises(Exception, match="can be read by others: chmod 600"):
        load_keys(folder, "node")


def test_tcp_without_keys_is_refused_in_one_line_unless_insecure(tmp_path, capsys):
    s = scenario(tmp_path, duration=0.1)
    port = free_port()
    out = str(tmp_path / "r.npz")
    bind = ["--nodes", "external", "--bind", f"tcp://127.0.0.1:{port}", "--quiet"]
    assert main(["simulate", str(s.source), "--out", out, *bind]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "need a key set" in err[0] and "--insecure" in err[0]
    assert main(["node", str(s.source), "--arm", "end", "--connect", f"tcp://127.0.0.1:{port}"]) == 2
    assert "need a key set" in capsys.readouterr().err


def test_a_rogue_without_an_authorized_key_gets_nothing_and_changes_nothing(tmp_path):
    keys = tmp_path / "keys"
    write_keys(keys)
    own_public, own_secret = zmq.curve_keypair()  # a key pair the plant does not know
    plant_public = load_keys(keys, "node").plant_public
    plain, unknown = Rogue("", "end"), Rogue("", "elbow", curve=(own_public, own_secret, plant_public))
    result, local = run_with(tmp_path, [plain, unknown], keys=keys)
    assert plain.heard == [] and unknown.heard == []  # no welcome, no session, nothing
    assert result.alive.all() and np.max(np.abs(result.q - local.q)) <= 1e-12
    assert "open" not in "\n".join(result.summary().lines())


def test_an_open_run_says_so_and_no_rogue_takes_an_arm_that_is_served(tmp_path):
    """With --insecure a rogue under a served arm's name gets no handover and no say."""
    takeover, huge = Rogue("", "end"), Rogue("", "stranger", huge=10_000_000)
    s_result, local = run_with(tmp_path, [], insecure=True)
    assert "TCP endpoint was open" in "\n".join(s_result.summary().lines())
    result, local = run_with(tmp_path, [takeover, huge], early=False, insecure=True)
    assert result.alive.all() and np.max(np.abs(result.q - local.q)) <= 1e-12
    assert result.final_errors()[1] == pytest.approx(local.final_errors()[1], abs=1e-12)


def test_the_plant_holds_no_message_longer_than_the_protocols(tmp_path):
    s = scenario(tmp_path, duration=0.1)
    plant = Plant(s.build(), f"tcp://127.0.0.1:{free_port()}")
    try:
        largest = plant.link.socket.getsockopt(zmq.MAXMSGSIZE)
        assert ANSWER.size + 16 * 3 <= largest <= 2048
        assert plant.link.socket.getsockopt(zmq.HANDSHAKE_IVL) == 2000  # half-open handshakes dropped soon
    finally:
        plant.close()


def test_hellos_are_rate_limited(tmp_path):
    """A burst of 200 hellos for one arm is answered about once per HELLO_INTERVAL, not 200 times."""
    from virtualarm_pin.distributed.plant import HELLO_INTERVAL, NodesLost

    s = scenario(tmp_path, duration=0.1)
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    plant = Plant(s.build(), endpoint)
    socket = zmq.Context.instance().socket(zmq.DEALER)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.IDENTITY, b"elbow")
    socket.connect(endpoint)
    try:
        for _ in range(200):
            socket.send_multipart([HELLO, b"elbow"])
        waited = 0.3
        with pytest.raises(NodesLost):
            plant.wait_for_nodes(waited)
        welcomes = 0
        while socket.poll(100):
            welcomes += socket.recv_multipart()[0] == b"welcome"
        assert 1 <= welcomes <= waited / HELLO_INTERVAL + 2
    finally:
        socket.close()
        plant.close()


def test_a_key_per_arm_serves_that_arm_alone(tmp_path, capsys):
    """`virtualarm keys DIR --arms ...`: a pair per arm; one arm's key is refused for another arm."""
    from virtualarm_pin.distributed.protocol import REFUSED

    keys = tmp_path / "keys"
    assert main(["keys", str(keys), "--arms", "elbow", "end"]) == 0
    assert "nodes/<arm>.key" in capsys.readouterr().out
    for arm in ("elbow", "end"):
        assert stat.S_IMODE(os.stat(keys / "nodes" / f"{arm}.key_secret").st_mode) == 0o600
        assert (keys / "authorized" / f"{arm}.key").is_file()
    assert not (keys / "node.key").exists()
    elbow = load_keys(keys, "node", arm="elbow")
    assert elbow.node_public == zmq.auth.load_certificate(keys / "nodes" / "elbow.key")[0]
    impostor = Rogue("", "end", curve=(elbow.node_public, elbow.node_secret, elbow.plant_public))
    result, local = run_with(tmp_path, [impostor], keys=keys)
    refused = [frames for frames in impostor.heard if frames[0] == REFUSED]
    assert refused and b"authorized for elbow, not for 'end'" in refused[0][1]
    assert not any(frames[0] == b"welcome" for frames in impostor.heard)
    assert result.alive.all() and np.max(np.abs(result.q - local.q)) <= 1e-12  # the real nodes ran it
    assert result.meta["node_refusals"]["count"] >= 1
    assert any(line.startswith("  nodes refused: ") for line in result.summary().lines())


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda keys: os.chmod(keys / "authorized", 0o777), "can be written by others"),
        (
            lambda keys: (keys / "authorized" / "junk.key").write_text("not a key"),
            "junk.key is not a public key",
        ),
        (lambda keys: [p.unlink() for p in (keys / "authorized").iterdir()], "holds no key"),
    ],
    ids=["writable", "garbage", "empty"],
)
def test_the_plant_refuses_an_authorized_folder_it_cannot_trust(tmp_path, damage, message):
    keys = tmp_path / "keys"
    write_keys(keys, ["elbow", "end"])
    damage(keys)
    with pytest.raises(Exception, match=message):
        load_keys(keys, "plant")


def test_a_node_whose_key_the_plant_refuses_ends_saying_so(tmp_path):
    from virtualarm_pin.distributed import run_node
    from virtualarm_pin.distributed.keys import KeySet
    from virtualarm_pin.exceptions import NodeNotJoined

    keys = tmp_path / "keys"
    write_keys(keys, ["elbow", "end"])
    s = scenario(tmp_path, duration=0.1)
    plant = Plant(s.build(), f"tcp://127.0.0.1:{free_port()}", keys=load_keys(keys, "plant"))
    public, secret = zmq.curve_keypair()  # a pair the plant does not know (a tampered key)
    stranger = KeySet(keys, load_keys(keys, "node", arm="end").plant_public, None, public, secret)
    try:
        with pytest.raises(NodeNotJoined, match="refused this node's key"):
            run_node(s.build(), "end", plant.endpoint, keys=stranger)
        with pytest.raises(NodeNotJoined, match=r"no plant at .* welcomed this node .* within 1 s"):
            run_node(s.build(), "end", f"tcp://127.0.0.1:{free_port()}", keys=stranger, join_wait=1.0)
    finally:
        plant.close()


def test_a_key_holder_that_joins_first_and_lies_is_dropped_and_the_real_node_serves_the_arm(tmp_path):
    """Every node shared one pair, and one NaN from whoever joined first left the arm dead all run."""
    from test_nodes import FakeNode

    keys = tmp_path / "keys"
    write_keys(keys, ["elbow", "end"])
    s = scenario(tmp_path, duration=5.0)  # long enough for the real node's next hello (0.5 s)
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    own = load_keys(keys, "node", arm="elbow")
    liar = FakeNode(endpoint, "elbow", "garbage", curve=(own.node_public, own.node_secret, own.plant_public))
    liar.start()  # first at the port: it is welcomed for the elbow
    nodes = spawn_nodes(str(s.source), ["elbow", "end"], endpoint, keys)
    try:
        result = run_distributed(s, s.build(), spawn=False, endpoint=endpoint, keys=keys)
    finally:
        stop_processes(nodes)
    liar.join(timeout=5)
    assert not result.alive[0, 0] or not result.alive[1, 0]  # the liar's step
    back = np.flatnonzero(result.alive[:, 0])
    assert back.size > 0 and result.alive[back[0] :, 0].all() and back[0] < len(result.t) - 100
    assert result.meta["node_faults"]["count"] >= 1 and result.meta["certified"] is False


def test_a_damaged_secret_key_is_one_line(tmp_path):
    """A truncated secret key gave a traceback; one that lost its secret line went on silently."""
    keys = tmp_path / "keys"
    write_keys(keys, ["end"])
    node_secret = keys / "nodes" / "end.key_secret"
    node_secret.write_text(node_secret.read_text()[:40])
    with pytest.raises(Exception, match=r"end\.key_secret is not a key file"):
        load_keys(keys, "node", arm="end")
    plant_secret = keys / "plant.key_secret"
    plant_secret.write_text(plant_secret.read_text().replace("secret-key", "secret-kex"))
    with pytest.raises(Exception, match=r"plant\.key_secret holds no secret key"):
        load_keys(keys, "plant")


class Flood(Rogue):
    """Keyless connection attempts at the plant's port, each handshake held 5 ms, until told to stop."""

    def run(self) -> None:
        context = zmq.Context()
        public, secret = zmq.curve_keypair()
        server = self.curve[2] if self.curve else zmq.curve_keypair()[0]
        try:
            for _ in range(20_000):  # bounded: at most some 100 s
                if self.done.is_set():
                    return
                socket = context.socket(zmq.DEALER)
                socket.setsockopt(zmq.LINGER, 0)
                socket.curve_publickey, socket.curve_secretkey, socket.curve_serverkey = (
                    public,
                    secret,
                    server,
                )
                socket.connect(self.endpoint)
                self.done.wait(0.005)
                socket.close()
                self.heard.append([])
        finally:
            context.term()


def test_a_flood_of_keyless_connections_does_not_stop_the_run(tmp_path):
    """~620 keyless attempts a second ended a run ("no subsystem answered step 104", 3 of 3)."""
    keys = tmp_path / "keys"
    write_keys(keys, ["elbow", "end"])
    plant_public = load_keys(keys, "node", arm="end").plant_public
    floods = [Flood("", "x", curve=(b"", b"", plant_public)) for _ in range(2)] + [
        Flood("", "y") for _ in range(2)
    ]
    result, local = run_with(tmp_path, floods, early=False, keys=keys)
    assert sum(len(f.heard) for f in floods) > 100  # the flood ran while the run did
    assert result.alive.all() and np.max(np.abs(result.q - local.q)) <= 1e-12
