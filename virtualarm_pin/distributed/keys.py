"""Who may join a plant over TCP: CURVE key pairs of the plant and its nodes.

``virtualarm keys DIR --arms NAME ...`` writes a key set with a key pair per arm (:func:`write_keys`):

- ``DIR/plant.key`` (public) and ``DIR/plant.key_secret``: the plant's pair;
- ``DIR/nodes/<arm>.key`` and ``DIR/nodes/<arm>.key_secret``: the pair of the node that serves
  that arm;
- ``DIR/authorized/<arm>.key``: the public keys the plant admits, each for the arm its file is
  named after. A key in ``authorized/node.key`` may serve every arm: that is the key set
  ``virtualarm keys DIR`` writes without ``--arms`` (one pair, ``DIR/node.key``, for all nodes).

The folders are the owner's only (0700) and every secret file is 0600. The plant needs its pair and
``authorized/``, which it refuses where others may write to it, where it holds no key or a file
that is not one; a node on another machine needs ``plant.key`` and its own pair. Over TCP the
plant's ROUTER and PUB are CURVE servers behind a ZAP handler that admits only the authorized
public keys, so a process without one of them gets nothing (no welcome, no session, no broadcast,
which is encrypted too) and cannot send an answer that counts; the plant then ties each
authenticated key to the arms it may serve (:attr:`KeySet.arms`), so that a key of one arm's
node cannot serve another. Spawned nodes on one machine use the private Unix-socket folder
instead, or a key set made for the run where they are bound to TCP.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from virtualarm_pin.exceptions import ParameterError

PLANT, NODE, NODES, AUTHORIZED = "plant", "node", "nodes", "authorized"
#: What may serve every arm, in :attr:`KeySet.arms`.
EVERY = None


@dataclass(frozen=True)
class KeySet:
    """A key set as one side of a run reads it.

    Attributes:
        folder: where it lies.
        plant_public: the plant's public key (Z85 bytes); plant_secret: its secret (None on a node).
        node_public, node_secret: the node's pair (None on the plant).
        arms: on the plant, each admitted public key (Z85 bytes) and the arms it may serve
            (EVERY: all).

    """

    folder: Path
    plant_public: bytes
    plant_secret: bytes | None
    node_public: bytes | None
    node_secret: bytes | None
    arms: dict[bytes, frozenset[str] | None] | None = None

    def may_serve(self, key: bytes | None, arm: str) -> str | None:
        """Why the node of this public key may not serve ``arm``; None where it may."""
        if self.arms is None or key is None:
            return None
        allowed = self.arms.get(key, frozenset())
        if allowed is EVERY or arm in allowed:
            return None
        return f"its key is authorized for {', '.join(sorted(allowed)) or 'no arm'}, not for {arm!r}"

    @property
    def authorized(self) -> Path:
        """The folder of the nodes' public keys the plant admits."""
        return self.folder / AUTHORIZED


def write_keys(folder: str | Path, arms: Sequence[str] = ()) -> list[Path]:
    """Write a new key set into ``folder`` (created, 0700); returns the files written.

    With ``arms``, a pair per arm (``nodes/<arm>.key``) authorized for that arm alone; without,
    one pair (``node.key``) for every arm.

    Raises:
        ParameterError: the folder holds a key set already (one is never overwritten), or an arm
            name that cannot name a file.

    """
    root = Path(folder)
    if any((root / f).exists() for f in (f"{PLANT}.key_secret", f"{NODE}.key_secret", NODES)):
        raise ParameterError("keys", f"{root} holds a key set already; remove it or choose another folder")
    for arm in arms:
        if not arm or arm != Path(arm).name or arm.startswith(".") or arm == NODE:
            raise ParameterError("--arms", f"{arm!r} cannot name a key file (no '/', no leading '.')")
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(root, 0o700)
    (root / AUTHORIZED).mkdir(mode=0o700, exist_ok=True)
    written = _pair(root, PLANT)
    if not arms:
        written += _pair(root, NODE)
        written.append(Path(shutil.copy(root / f"{NODE}.key", root / AUTHORIZED / f"{NODE}.key")))
    else:
        (root / NODES).mkdir(mode=0o700, exist_ok=True)
        for arm in arms:
            written += _pair(root / NODES, arm)
            written.append(Path(shutil.copy(root / NODES / f"{arm}.key", root / AUTHORIZED / f"{arm}.key")))
    return written


def _pair(folder: Path, name: str) -> list[Path]:
    """A CURVE pair ``name.key`` and ``name.key_secret`` (0600) in ``folder``."""
    import zmq.auth

    public, secret = zmq.auth.create_certificates(folder, name)
    os.chmod(secret, 0o600)
    return [Path(public), Path(secret)]


def _authorized(folder: Path) -> dict[bytes, frozenset[str] | None]:
    """The admitted public keys and the arms each may serve, checked (ParameterError naming what)."""
    import zmq.auth

    if not folder.is_dir():
        raise ParameterError("--keys", f"{folder} is missing: no node could join")
    if folder.stat().st_mode & 0o022:
        raise ParameterError(
            "--keys", f"{folder} can be written by others (a key put there joins): chmod 700 it"
        )
    arms: dict[bytes, set[str] | None] = {}
    for path in sorted(folder.glob("*.key")):
        try:
            public, _ = zmq.auth.load_certificate(path)
        except (OSError, ValueError) as exc:
            raise ParameterError("--keys", f"{path} is not a public key file: {exc}") from None
        if path.stem == NODE or arms.get(public, set()) is EVERY:
            arms[public] = EVERY
        else:
            arms.setdefault(public, set()).add(path.stem)  # type: ignore[union-attr]
    if not arms:
        raise ParameterError("--keys", f"{folder} holds no key (*.key): no node could join")
    return {key: None if a is None else frozenset(a) for key, a in arms.items()}


def load_keys(folder: str | Path, role: str, arm: str | None = None) -> KeySet:
    """The key set in ``folder`` as the ``role`` ("plant" or "node") needs it.

    A node of ``arm`` takes its own pair (``nodes/<arm>.key``) where there is one, else the
    shared ``node.key``.

    Raises:
        ParameterError: a file it needs is missing or unreadable, a secret file others can read,
            or (the plant) an ``authorized/`` others may write to, empty or holding a file that
            is no key.

    """
    import zmq.auth

    root = Path(folder)

    def read(path: Path, secret: bool) -> tuple[bytes, bytes | None]:
        if not path.is_file():
            raise ParameterError("--keys", f"{path} is missing (virtualarm keys DIR writes a key set)")
        if secret and path.stat().st_mode & 0o077:
            raise ParameterError("--keys", f"{path} can be read by others: chmod 600 it")
        try:
            public, private = zmq.auth.load_certificate(path)
        except (OSError, ValueError) as exc:
            raise ParameterError("--keys", f"{path} is not a key file: {exc}") from None
        if secret and private is None:
            raise ParameterError(
                "--keys", f"{path} holds no secret key (damaged?): virtualarm keys writes a new set"
            )
        return public, private

    if role == PLANT:
        public, secret = read(root / f"{PLANT}.key_secret", True)
        return KeySet(root, public, secret, None, None, arms=_authorized(root / AUTHORIZED))
    plant_public, _ = read(root / f"{PLANT}.key", False)
    own = root / NODES / f"{arm}.key_secret"
    node_public, node_secret = read(
        own if arm is not None and own.exists() else root / f"{NODE}.key_secret", True
    )
    return KeySet(root, plant_public, None, node_public, node_secret)
