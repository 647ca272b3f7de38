"""How the plant's and the nodes' messages travel: ZeroMQ, or datagrams on one machine.

The messages (:mod:`.protocol`) are the same on both; the endpoint's scheme picks the transport.

- ``tcp://HOST:PORT``: ZeroMQ. The plant binds a ROUTER (one conversation per
  node, named after its arm) and a PUB beside it (each step's state, once, to every node); a node
  connects a DEALER and a SUB. Nodes on other machines use this.
- ``unix:///FOLDER``: Unix datagram sockets in a private folder, for nodes on the plant's
  machine (``simulate --nodes spawn``). The plant binds ``FOLDER/plant``, each node
  ``FOLDER/<random>`` and says hello from there; the plant sends each step's state to every node
  it welcomed, one datagram each. No ZeroMQ I/O thread stands between a socket and its process,
  so a round trip costs one wake-up each way (15 us here against ZeroMQ's 100 us, measured with
  bare ping-pongs). The plant never blocks on a node: a node whose queue is full misses that
  datagram, and so its deadline.

A message is a list of frames; a datagram carries them each behind its length (4 bytes).
"""

from __future__ import annotations

import os
import secrets
import select
import socket
import struct
from pathlib import Path
from typing import TYPE_CHECKING

from virtualarm_pin.distributed.protocol import EVENTS, NOBLOCK, POLLIN, SNDMORE
from virtualarm_pin.exceptions import ParameterError

if TYPE_CHECKING:
    from virtualarm_pin.distributed.keys import KeySet

UNIX = "unix://"
#: How long the plant waits for a peer's handshake to complete [ms] (ZeroMQ's default is 30 s): a
#: flood of connections that never finish their handshake holds at most this much of them open.
HANDSHAKE_MS = 2000
#: The longest path a Unix socket takes (Linux: 108 bytes with its terminating zero).
MAX_PATH = 107
#: The largest datagram taken [bytes]: an ask of 80 arms and 40 joints is 1.3 kB.
DATAGRAM = 1 << 16
_LENGTH = struct.Struct("<I")


def pack(frames: list[bytes]) -> bytes:
    """Frames as one datagram."""
    return b"".join(_LENGTH.pack(len(f)) + f for f in frames)


def unpack(datagram: bytes) -> list[bytes]:
    """The frames of a datagram ([] where it is not one)."""
    frames, at = [], 0
    while at + _LENGTH.size <= len(datagram):
        (size,) = _LENGTH.unpack_from(datagram, at)
        at += _LENGTH.size
        if at + size > len(datagram):
            return []
        frames.append(datagram[at : at + size])
        at += size
    return frames if at == len(datagram) else []


class ZmqPlantLink:
    """The plant's ROUTER and PUB sockets (``tcp://``; ``ipc://``, which has no keys, is refused).

    With ``keys`` both are CURVE servers that admit only the authorized nodes' public keys
    (:mod:`.keys`). A name already connected is not handed over to a second peer, and a message
    longer than ``max_message`` bytes disconnects its sender before it is held.
    """

    def __init__(self, endpoint: str, keys: KeySet | None = None, max_message: int = DATAGRAM) -> None:
        import zmq

        context: zmq.Context = zmq.Context.instance()
        self.authenticator = None
        self.sender: bytes | None = None  # the public key of the last message's sender (with keys)
        if keys is not None:
            from zmq.auth.thread import ThreadAuthenticator

            self.authenticator = ThreadAuthenticator(context)
            self.authenticator.start()
            self.authenticator.configure_curve(domain="*", location=str(keys.authorized))
        self.socket: zmq.Socket = context.socket(zmq.ROUTER)
        self.pub: zmq.Socket = context.socket(zmq.PUB)
        for sock, largest in ((self.socket, max_message), (self.pub, 1024)):  # a PUB hears subscriptions
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.MAXMSGSIZE, largest)
            sock.setsockopt(zmq.HANDSHAKE_IVL, HANDSHAKE_MS)  # a handshake left open is dropped soon
            if keys is not None:
                sock.curve_secretkey, sock.curve_publickey = keys.plant_secret, keys.plant_public
                sock.curve_server = True
        self.socket.bind(endpoint)
        pub = endpoint.rsplit(":", 1)[0] + ":*" if endpoint.startswith("tcp://") else endpoint + ".pub"
        self.pub.bind(pub)  # beside the ROUTER: the same host, any port
        self.published = self.pub.getsockopt_string(zmq.LAST_ENDPOINT)

    def broadcast(self, message: bytes) -> None:
        """To every subscribed node."""
        self.pub.send(message)

    def send(self, identity: bytes, *frames: bytes) -> None:
        """To one node."""
        self.socket.send(identity, SNDMORE)
        for frame in frames[:-1]:
            self.socket.send(frame, SNDMORE)
        self.socket.send(frames[-1])

    def queued(self) -> bool:
        """Whether a message is waiting (a socket option: no system call)."""
        return bool(int(self.socket.get(EVENTS)) & POLLIN)

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for a message."""
        return bool(self.socket.poll(max(1, int(timeout * 1000))))

    def receive(self) -> list[bytes]:
        """One whole message, the sender's identity first (frame by frame: ``more`` is cheap).

        With keys, :attr:`sender` is then the sender's public key (Z85), as CURVE authenticated it.
        """
        frame = self.socket.recv(NOBLOCK, copy=False)
        frames = [frame.bytes]
        while frame.more:
            frame = self.socket.recv(copy=False)
            frames.append(frame.bytes)
        if self.authenticator is not None:
            self.sender = str(frame.get("User-Id")).encode()
        return frames

    def close(self) -> None:
        """Close both sockets (and stop the authenticator)."""
        self.socket.close()
        self.pub.close()
        if self.authenticator is not None:
            self.authenticator.stop()


class DatagramPlantLink:
    """The plant's Unix datagram socket (``unix:///FOLDER`` endpoints)."""

    def __init__(self, endpoint: str) -> None:
        self.folder = Path(endpoint[len(UNIX) :])
        self.path = str(self.folder / "plant")
        if not self.folder.is_dir():
            raise ParameterError("--bind", f"{endpoint}: no such folder (a unix:// endpoint names a folder)")
        if len(self.path) + 20 > MAX_PATH:  # room for the nodes' names beside it
            raise ParameterError("--bind", f"{endpoint}: the folder's path is too long for a Unix socket")
        self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.socket.bind(self.path)
        self.socket.setblocking(False)
        self.published = endpoint
        self.addresses: dict[bytes, str] = {}  # arm -> the node's address, from its hello
        self.senders: dict[str, bytes] = {}  # and back
        self.sender: bytes | None = None  # no keys here: the folder's owner is trusted
        self._next: list[bytes] | None = None

    def broadcast(self, message: bytes) -> None:
        """To every node that said hello, one datagram each."""
        datagram = pack([message])
        for address in list(self.addresses.values()):
            self._send(datagram, address)

    def send(self, identity: bytes, *frames: bytes) -> None:
        """To one node."""
        address = self.addresses.get(identity)
        if address is not None:
            self._send(pack(list(frames)), address)

    def _send(self, datagram: bytes, address: str) -> None:
        try:
            self.socket.sendto(datagram, address)
        except (BlockingIOError, ConnectionRefusedError, FileNotFoundError):
            pass  # full or gone: that node misses it, and its deadline

    def queued(self) -> bool:
        """Whether a message is waiting (read ahead: a datagram socket has no cheaper test)."""
        if self._next is None:
            self._next = self._read()
        return self._next is not None

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for a message."""
        if self.queued():
            return True
        self.socket.settimeout(max(timeout, 1e-4))
        try:
            datagram, address = self.socket.recvfrom(DATAGRAM)
        except (TimeoutError, BlockingIOError):
            return False
        finally:
            self.socket.setblocking(False)
        self._next = self._frames(datagram, address)
        return True

    def receive(self) -> list[bytes]:
        """One whole message, the sender's arm first (the arm named in its hello; b"" if unknown)."""
        if not self.queued():
            raise BlockingIOError("no message")
        frames, self._next = self._next, None
        return frames  # type: ignore[return-value]

    def _read(self) -> list[bytes] | None:
        try:
            return self._frames(*self.socket.recvfrom(DATAGRAM))
        except BlockingIOError:
            return None

    def _frames(self, datagram: bytes, address: str) -> list[bytes]:
        frames = unpack(datagram)
        if len(frames) == 2 and frames[0] == b"hello":  # a node's hello names its arm
            self.senders.pop(self.addresses.get(frames[1], ""), None)
            self.addresses[frames[1]] = address  # a node that comes back takes its name again
            self.senders[address] = frames[1]
        return [self.senders.get(address, b""), *frames]

    def close(self) -> None:
        """Close the socket and remove its file."""
        self.socket.close()
        if os.path.exists(self.path):
            os.unlink(self.path)


class ZmqNodeLink:
    """A node's DEALER (named after its arm) and SUB sockets; CURVE clients of the plant with ``keys``."""

    def __init__(self, connect: str, arm: str, linger_s: float, keys: KeySet | None = None) -> None:
        import zmq

        context: zmq.Context = zmq.Context.instance()
        self.connect = connect
        self.socket: zmq.Socket = context.socket(zmq.DEALER)
        self.broadcasts: zmq.Socket = context.socket(zmq.SUB)
        for sock in (self.socket, self.broadcasts):
            if keys is not None:
                sock.curve_secretkey, sock.curve_publickey = keys.node_secret, keys.node_public
                sock.curve_serverkey = keys.plant_public
        # the arm, and a name of this process's own: a node that comes back after a faulty one
        # (its connection still open) is another peer, which the plant can welcome
        self.socket.setsockopt(zmq.IDENTITY, f"{arm}#{secrets.token_hex(4)}".encode())
        self.socket.setsockopt(zmq.LINGER, int(linger_s * 1000))
        self.monitor = self.socket.get_monitor_socket(zmq.EVENT_HANDSHAKE_FAILED_AUTH) if keys else None
        self.socket.connect(connect)
        self.broadcasts.setsockopt(zmq.LINGER, 0)
        self.broadcasts.setsockopt(zmq.SUBSCRIBE, b"")

    def send(self, *frames: bytes) -> None:
        """To the plant; dropped where its queue is full (a cut request path must not hold the node)."""
        import zmq

        try:
            self.socket.send_multipart(list(frames), flags=zmq.NOBLOCK)
        except zmq.Again:
            pass  # the plant misses this answer's deadline, and the node still hears whether it is there

    def receive(self) -> list[bytes]:
        """A message sent to this node alone (the welcome)."""
        return self.socket.recv_multipart()

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for a message sent to this node alone."""
        return bool(self.socket.poll(max(1, int(timeout * 1000))))

    def subscribe(self, published: str) -> None:
        """Receive the broadcasts published there (the PUB's port on the host it reaches)."""
        from virtualarm_pin.distributed.protocol import pub_endpoint

        self.broadcasts.connect(pub_endpoint(self.connect, published))

    def broadcast(self) -> bytes:
        """The next broadcast (the plant's PUB sends single frames only)."""
        return self.broadcasts.recv()

    def heard(self, timeout: float) -> bool:
        """Whether a broadcast arrives within ``timeout`` [s]."""
        return bool(self.broadcasts.poll(max(1, int(timeout * 1000))))

    def refused(self) -> bool:
        """Whether the plant refused this node's key (CURVE's handshake failed its authentication)."""
        return self.monitor is not None and bool(self.monitor.poll(0))

    def close(self) -> None:
        """Close both sockets (and the monitor)."""
        if self.monitor is not None:
            self.socket.disable_monitor()
            self.monitor.close()
        self.socket.close()
        self.broadcasts.close()


class DatagramNodeLink:
    """A node's Unix datagram socket, bound in the plant's folder under a random name."""

    def __init__(self, connect: str) -> None:
        folder = Path(connect[len(UNIX) :])
        self.plant = str(folder / "plant")
        self.path = str(folder / f"node-{secrets.token_hex(6)}")
        self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.socket.bind(self.path)

    def send(self, *frames: bytes) -> None:
        """To the plant."""
        try:
            self.socket.sendto(pack(list(frames)), self.plant)
        except (ConnectionRefusedError, FileNotFoundError):
            pass  # the plant is gone: its stop, or nothing, follows

    def receive(self) -> list[bytes]:
        """The next message (a welcome, a stop, or a broadcast, as frames)."""
        return unpack(self.socket.recv(DATAGRAM))

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for a message."""
        return bool(select.select([self.socket], [], [], timeout)[0])

    def subscribe(self, published: str) -> None:
        """The broadcasts come to this socket already."""

    def broadcast(self) -> bytes:
        """The next single-frame message (b"" for anything else)."""
        frames = self.receive()
        return frames[0] if len(frames) == 1 else b""

    def heard(self, timeout: float) -> bool:
        """Whether a broadcast arrives within ``timeout`` [s]."""
        return self.wait(timeout)

    def refused(self) -> bool:
        """Never: the folder has no keys."""
        return False

    def close(self) -> None:
        """Close the socket and remove its file."""
        self.socket.close()
        if os.path.exists(self.path):
            os.unlink(self.path)


def plant_link(
    endpoint: str, keys: KeySet | None = None, max_message: int = DATAGRAM
) -> ZmqPlantLink | DatagramPlantLink:
    """The plant's side of the transport its endpoint names (``keys``: ZeroMQ's CURVE)."""
    if endpoint.startswith(UNIX):
        return DatagramPlantLink(endpoint)
    return ZmqPlantLink(endpoint, keys, max_message)


def node_link(
    connect: str, arm: str, linger_s: float = 0.0, keys: KeySet | None = None
) -> ZmqNodeLink | DatagramNodeLink:
    """A node's side of the transport its endpoint names (``keys``: ZeroMQ's CURVE)."""
    return (
        DatagramNodeLink(connect) if connect.startswith(UNIX) else ZmqNodeLink(connect, arm, linger_s, keys)
    )
