"""Visual meshes the browser can draw: those it cannot take as they are, converted (trimesh).

Meshcat hands a mesh file to three.js as it is. Some files it cannot draw: an OBJ of several
objects (pybullet_data's Panda: link5, link6, the hand; "Cannot set properties of null (setting
'uuid')" in the page, and the link missing), a binary STL whose normals are zero (drawn black),
a format other than OBJ, STL or DAE (``.ply``, ``.glb``: not drawn at all). :func:`drawable`
gives a copy of a visual model whose such meshes point at converted copies (one binary STL each,
its normals computed, in the scale of the original: the model's ``meshScale`` still applies) in a
folder of the caller's, and names every one it converted, or could not, in one warning.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin

#: The mesh formats the browser draws from their files.
DRAWN = (".obj", ".stl", ".dae")


def _objects(path: Path) -> int:
    """How many objects (``o`` or ``g`` lines) an OBJ file holds."""
    with path.open("rb") as file:
        return sum(1 for line in file if line[:2] in (b"o ", b"g "))


def _flat_normals(path: Path) -> bool:
    """Whether a binary STL's facet normals are all zero (an ASCII one: False)."""
    data = path.read_bytes()
    if len(data) < 84 or (data[:5] == b"solid" and b"facet" in data[:1024]):
        return False
    count = int(np.frombuffer(data[80:84], dtype="<u4")[0])
    if len(data) < 84 + 50 * count or count == 0:
        return False
    records = np.frombuffer(data[84 : 84 + 50 * count], dtype=np.uint8).reshape(count, 50)
    normals = records[:, :12].copy().view("<f4")
    return not np.any(normals)


def why_not_drawn(path: Path) -> str | None:
    """Why the browser cannot draw the mesh file as it is; None where it can."""
    suffix = path.suffix.lower()
    if suffix not in DRAWN:
        return f"a {suffix or 'suffixless'} file"
    if suffix == ".obj" and _objects(path) > 1:
        return "an OBJ of several objects"
    if suffix == ".stl" and _flat_normals(path):
        return "an STL without normals"
    return None


def _converted(path: Path, folder: Path, index: int) -> Path:
    """The mesh as one binary STL in ``folder`` (trimesh joins its objects, computes its normals)."""
    import trimesh

    mesh = trimesh.load(str(path), force="mesh")
    out = folder / f"{index}-{path.stem}.stl"
    mesh.export(str(out))
    return out


def drawable(visual: pin.GeometryModel, folder: Path) -> pin.GeometryModel:
    """A copy of ``visual`` whose meshes the browser cannot draw point at converted copies in ``folder``."""
    out = visual.copy()
    done, failed = [], []
    for index, geometry in enumerate(out.geometryObjects):
        path = Path(geometry.meshPath)
        if not geometry.meshPath or not path.is_file():
            continue  # a primitive (its kind's name), or drawn from the mesh coal loaded
        why = why_not_drawn(path)
        if why is None:
            continue
        try:
            geometry.meshPath = str(_converted(path, folder, index))
        except Exception as exc:
            failed.append(f"{path.name} ({why}: {exc})")
            continue
        out.geometryObjects[index] = geometry
        done.append(f"{path.name} ({why})")
    if done or failed:
        parts = [f"{len(done)} drawn from converted copies: {', '.join(done)}"] if done else []
        parts += [f"{len(failed)} may not be drawn: {', '.join(failed)}"] if failed else []
        warnings.warn("replay: of the robot's visual meshes, " + "; ".join(parts), stacklevel=2)
    return out
