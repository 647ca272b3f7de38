"""Who may join a plant over TCP: CURVE key pairs of the plant and its nodes.

``virtualarm keys DIR`` writes a key set (:func:`write_keys`):

- ``DIR/plant.key`` (public) and ``DIR/plant.key_secret``: the plant's pair;
- ``DIR/node.key`` and ``DIR/node.key_secret``: the nodes' pair;
- ``DIR/authorized/``: the public keys of the nodes the plant lets in (``node.key``; add others).

The folders are the owner's only (0700) and every secret file is 0600. The plant needs its pair and
``authorized/``; a node on another machine needs ``plant.key`` and the nodes' pair. Over TCP the
plant's ROUTER and PUB are CURVE servers behind a ZAP handler that admits only the authorized
public keys, so a process without one of them gets nothing (no welcome, no session, no broadcast,
which is encrypted too) and cannot send an answer that counts. Spawned nodes on one machine use
the private Unix-socket folder instead, or a key set made for the run where they are bound to TCP.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from virtualarm_pin.exceptions import ParameterError

PLANT, NODE, AUTHORIZED = "plant", "node", "authorized"


@dataclass(frozen=True)
class KeySet:
    """A key set as one side of a run reads it.

    Attributes:
        folder: where it lies.
        plant_public: the plant's public key (Z85 bytes); plant_secret: its secret (None on a node).
        node_public, node_secret: the nodes' pair (None on the plant).
        authorized: the folder of the public keys the plant admits.

    """

    folder: Path
    plant_public: bytes
    plant_secret: bytes | None
    node_public: bytes | None
    node_secret: bytes | None

    @property
    def authorized(self) -> Path:
        """The folder of the nodes' public keys the plant admits."""
        return self.folder / AUTHORIZED


def write_keys(folder: str | Path) -> list[Path]:
    """Write a new key set into ``folder`` (created, 0700); returns the files written.

    Raises:
        ParameterError: the folder holds a key set already (one is never overwritten).

    """
    import zmq.auth

    root = Path(folder)
    if (root / f"{PLANT}.key_secret").exists() or (root / f"{NODE}.key_secret").exists():
        raise ParameterError("keys", f"{root} holds a key set already; remove it or choose another folder")
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(root, 0o700)
    written = []
    for name in (PLANT, NODE):
        public, secret = zmq.auth.create_certificates(root, name)
        os.chmod(secret, 0o600)
        written += [Path(public), Path(secret)]
    (root / AUTHORIZED).mkdir(mode=0o700, exist_ok=True)
    written.append(Path(shutil.copy(root / f"{NODE}.key", root / AUTHORIZED / f"{NODE}.key")))
    return written


def load_keys(folder: str | Path, role: str) -> KeySet:
    """The key set in ``folder`` as the ``role`` ("plant" or "node") needs it.

    Raises:
        ParameterError: a file it needs is missing or unreadable, or a secret file others can read.

    """
    import zmq.auth

    root = Path(folder)

    def read(name: str, secret: bool) -> tuple[bytes, bytes | None]:
        path = root / (f"{name}.key_secret" if secret else f"{name}.key")
        if not path.is_file():
            raise ParameterError("--keys", f"{path} is missing (virtualarm keys DIR writes a key set)")
        if secret and path.stat().st_mode & 0o077:
            raise ParameterError("--keys", f"{path} can be read by others: chmod 600 it")
        try:
            return zmq.auth.load_certificate(path)
        except (OSError, ValueError) as exc:
            raise ParameterError("--keys", f"{path} is not a key file: {exc}") from None

    if role == PLANT:
        public, secret = read(PLANT, True)
        if not (root / AUTHORIZED).is_dir():
            raise ParameterError("--keys", f"{root / AUTHORIZED} is missing: no node could join")
        return KeySet(root, public, secret, None, None)
    plant_public, _ = read(PLANT, False)
    node_public, node_secret = read(NODE, True)
    return KeySet(root, plant_public, None, node_public, node_secret)
