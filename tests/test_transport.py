"""The nodes' transports (distributed/transport.py): datagram framing, and a plant that never
waits on a node that stops reading."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from virtualarm_pin.distributed.transport import DatagramPlantLink, pack, plant_link, unpack
from virtualarm_pin.exceptions import ParameterError


def test_frames_cross_a_datagram_as_they_were():
    for frames in ([], [b""], [b"hello", b"elbow"], [b"x" * 70_000, b"", b"\x00\x01"]):
        assert unpack(pack(frames)) == frames
    whole = pack([b"welcome", b"12345678"])
    assert unpack(whole[:-1]) == [] and unpack(whole + b"\x01") == []  # cut, or trailing bytes


def test_the_plant_never_blocks_on_a_node_that_stops_reading(tmp_path):
    folder = tmp_path
    plant = plant_link(f"unix://{folder}")
    assert isinstance(plant, DatagramPlantLink)
    node = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    node.bind(str(Path(folder) / "node"))
    node.sendto(pack([b"hello", b"elbow"]), plant.path)
    assert plant.wait(1.0) and plant.receive() == [b"elbow", b"hello", b"elbow"]
    start = time.monotonic()
    for _ in range(20_000):  # far beyond what a datagram queue holds
        plant.broadcast(b"x" * 200)
    assert time.monotonic() - start < 10  # it went on: the node misses them, and its deadline
    assert len(node.recv(1 << 16)) > 0  # it got the first ones
    node.close()
    plant.close()
    assert not (Path(folder) / "plant").exists()


def test_a_unix_endpoint_must_name_a_short_existing_folder(tmp_path):
    with pytest.raises(ParameterError, match="no such folder"):
        plant_link(f"unix://{tmp_path / 'missing'}")
    deep = tmp_path / ("d" * 100)
    deep.mkdir()
    with pytest.raises(ParameterError, match="too long for a Unix socket"):
        plant_link(f"unix://{deep}")
