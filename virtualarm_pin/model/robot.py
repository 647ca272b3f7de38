"""Robot loading: any URDF serial chain as a Pinocchio model plus its geometry.

A robot comes from a URDF file path, a URDF string, a bundled name (``planar3``, ``planar5``)
or ``erd:<name>`` (example-robot-data). Real URDFs are trees: the chain is the path from the
base to the ``tip`` frame, and every joint off that path (a gripper's fingers) is locked with
``pinocchio.buildReducedModel`` over the model and its geometry, which keeps the locked
bodies' inertia in their parents. Fixed joints are frames.

Users see one number per chain joint: an angle [rad] for revolute and continuous joints, a
displacement [m] for prismatic ones. Continuous joints are stored by Pinocchio as (cos, sin)
(nq = 2, nv = 1); :meth:`Robot.to_q` and :meth:`Robot.to_angles` convert.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
from lxml import etree

from virtualarm_pin.exceptions import ChainError, NameNotFound, RobotLoadError
from virtualarm_pin.model.urdf_check import check_urdf

BUNDLED = ("planar3", "planar5")

#: The 1-DoF joint types a chain may hold (Pinocchio's short names, less "JointModel"), with what
#: users call them. The compiled loop knows the same names (``_native.JOINTS``; a test checks).
JOINT_KINDS = {
    **dict.fromkeys(("RX", "RY", "RZ", "RevoluteUnaligned"), "revolute"),
    **dict.fromkeys(("RUBX", "RUBY", "RUBZ", "RevoluteUnboundedUnaligned"), "continuous"),
    **dict.fromkeys(("PX", "PY", "PZ", "PrismaticUnaligned"), "prismatic"),
}


def joint_kind(joint: pin.JointModel) -> str | None:
    """Return "revolute", "continuous" or "prismatic" for a 1-DoF joint, else None."""
    return JOINT_KINDS.get(joint.shortname().removeprefix("JointModel"))


class Geometry:
    """The visual and collision models of a chain, built when first asked for.

    Loading meshes takes most of a robot's load time (0.4 s for erd:panda) and a simulation
    needs none: only the replay, the MuJoCo plant's contacts and distances to other shapes ask.

    Args:
        build: the full model's (visual, collision) models; called once.
        full, to_lock, q_ref: how the chain was reduced from the full model (the same reduction
            is applied to the geometry).

    """

    def __init__(
        self,
        build: Callable[[], list[pin.GeometryModel]],
        full: pin.Model | None = None,
        to_lock: list[int] | None = None,
        q_ref: np.ndarray | None = None,
    ) -> None:
        self._build, self._full, self._to_lock, self._q_ref = build, full, to_lock or [], q_ref
        self._models: tuple[pin.GeometryModel, pin.GeometryModel] | None = None

    def __call__(self) -> tuple[pin.GeometryModel, pin.GeometryModel]:
        """(visual, collision), reduced with the model."""
        if self._models is None:
            geometries = self._build()
            if self._to_lock:
                _, geometries = pin.buildReducedModel(self._full, geometries, self._to_lock, self._q_ref)
            self._models = (geometries[0], geometries[1])
        return self._models


@dataclass(frozen=True)
class Robot:
    """A fixed-base serial chain: the reduced Pinocchio model and its geometry.

    Attributes:
        model: the chain alone (joints 1..m in chain order); frames of virtual arms are added
            to it by :mod:`virtualarm_pin.model.placement`.
        visual_model, collision_model: geometry, reduced with the model (may be empty).
        joint_names: the m chain joints, base to tip.
        joint_kinds: "revolute", "continuous" or "prismatic" for each chain joint.
        tip: the frame that ends the chain (the first of ``tips``).
        tips: the frames that end its chains: one for a serial chain, more for a tree (two arms
            on a torso), whose kept joints are the union of their base-to-tip chains.
        fixed_base: a floating base was fixed at the origin (``load_robot(fixed_base=True)``).
        source: what the robot was loaded from (a name, a path, or "<string>").
        urdf_text: the URDF text, so that a result file can rebuild the robot.
        locked: the joints locked away and their positions (user units).
        mjcf_path: the MJCF file of a robot loaded from one (the MuJoCo plant simulates it).
        srdf: an SRDF file whose ``disable_collisions`` the self-collision avoidance leaves out.

    """

    model: pin.Model
    geometry: Geometry
    joint_names: tuple[str, ...]
    joint_kinds: tuple[str, ...]
    tip: str
    source: str
    urdf_text: str
    locked: dict[str, float] = field(default_factory=dict)
    mjcf_path: str | None = None
    tips: tuple[str, ...] = ()
    fixed_base: bool = False
    srdf: str | None = None

    def __post_init__(self) -> None:
        if not self.tips:
            object.__setattr__(self, "tips", (self.tip,))

    @property
    def is_tree(self) -> bool:
        """Whether its kept joints branch (several tips)."""
        return any(self.model.parents[j] != j - 1 for j in range(1, self.model.njoints))

    @property
    def visual_model(self) -> pin.GeometryModel:
        """Its visual geometry (meshes loaded on first use)."""
        return self.geometry()[0]

    @property
    def collision_model(self) -> pin.GeometryModel:
        """Its collision geometry (meshes loaded on first use)."""
        return self.geometry()[1]

    @property
    def dof(self) -> int:
        """Number m of chain joints."""
        return self.model.nv

    @property
    def continuous(self) -> np.ndarray:
        """Boolean mask of the continuous joints (stored as cos, sin)."""
        return np.array([k == "continuous" for k in self.joint_kinds])

    def to_q(self, angles: np.ndarray) -> np.ndarray:
        """Pinocchio configuration (nq,) from one angle [rad] or displacement [m] per joint.

        ``angles`` may be one posture (m,) or a stack of them (..., m).
        """
        angles = np.asarray(angles, dtype=float)
        index, continuous, cos_index = self._q_index
        q = np.empty((*angles.shape[:-1], self.model.nq))
        q[..., index] = angles
        if cos_index.size:
            q[..., cos_index] = np.cos(angles[..., continuous])
            q[..., cos_index + 1] = np.sin(angles[..., continuous])
        return q

    @functools.cached_property
    def _q_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Index in q of each joint's value (its cos for continuous joints), and the mask."""
        index = np.array([self.model.joints[j + 1].idx_q for j in range(self.model.nv)])
        return index, self.continuous, index[self.continuous]

    @property
    def joints_in_q(self) -> np.ndarray:
        """Index in q of each chain joint's value (its cos for a continuous joint)."""
        return self._q_index[0]

    def to_angles(self, q: np.ndarray) -> np.ndarray:
        """One angle [rad] (in (-pi, pi] for continuous joints) or displacement per joint.

        ``q`` may be one configuration (nq,) or a stack of them (..., nq).
        """
        index, continuous, cos_index = self._q_index
        out = q[..., index]
        if cos_index.size:
            out[..., continuous] = np.arctan2(q[..., cos_index + 1], q[..., cos_index])
        return out

    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper joint limits in user units (-inf, inf for continuous joints)."""
        lower, upper = np.full(self.dof, -np.inf), np.full(self.dof, np.inf)
        for j, kind in enumerate(self.joint_kinds):
            if kind != "continuous":
                iq = self.model.joints[j + 1].idx_q
                lower[j] = self.model.lowerPositionLimit[iq]
                upper[j] = self.model.upperPositionLimit[iq]
        return lower, upper


def bundled_urdf_dir() -> Path:
    """Folder of the bundled URDF files (inside the installed package, or the clone's urdf/)."""
    packaged = Path(str(importlib.resources.files("virtualarm_pin"))) / "urdf"
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parents[2] / "urdf"  # virtualarm_pin/model/robot.py -> the clone


def erd_names() -> list[str]:
    """Names of the example-robot-data models."""
    from example_robot_data.robots_loader import ROBOTS

    return sorted(ROBOTS)


def _erd_urdf(name: str, fixed_base: bool = False) -> tuple[Path, list[Path]]:
    """URDF path and package folder of ``erd:<name>``."""
    try:
        from example_robot_data.robots_loader import ROBOTS, getModelPath
    except ImportError as exc:  # pragma: no cover - a base dependency
        raise RobotLoadError(
            "erd: models need example-robot-data-loaders (pip install example-robot-data-loaders)"
        ) from exc
    if name not in ROBOTS:
        raise NameNotFound("example-robot-data model", name, ROBOTS, where=f"erd:{name}")
    loader = ROBOTS[name]
    if not loader.urdf_filename:
        raise RobotLoadError(f"erd:{name} is described by SDF, not URDF; it cannot be loaded")
    if loader.free_flyer and not fixed_base:
        raise ChainError(
            f"erd:{name} has a floating base (example-robot-data gives it a free-flyer root "
            "joint); only fixed-base robots are supported: fixed_base = true loads it with its "
            "base fixed"
        )
    relative = Path(loader.path) / loader.urdf_subpath / loader.urdf_filename
    root = Path(getModelPath(str(relative)))
    return root / relative, [(root / "../..").resolve(), root.resolve()]


def _resolve_mesh(filename: str, base_dir: Path | None, package_dirs: list[Path]) -> Path | None:
    """Absolute path of a URDF mesh file name, or None when no such file exists."""
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        candidates = [d / rest for d in package_dirs]
        package, _, inner = rest.partition("/")
        candidates += [d / package / inner for d in package_dirs]
    elif filename.startswith("file://"):
        candidates = [Path(filename[len("file://") :])]
    else:
        path = Path(filename)
        candidates = [path] if path.is_absolute() else [(base_dir or Path.cwd()) / path]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    return None


def absolute_meshes(
    root: etree._Element, base_dir: Path | None, package_dirs: list[Path], source: str
) -> str:
    """URDF text for Pinocchio's geometry parser, mesh paths made absolute.

    A missing mesh is dropped with a warning: it must not stop the dynamics.
    """
    root = etree.fromstring(etree.tostring(root))
    for mesh in root.iter("mesh"):
        filename = mesh.get("filename", "")
        resolved = _resolve_mesh(filename, base_dir, package_dirs)
        if resolved is None:
            element = mesh.getparent().getparent()  # <visual> or <collision>
            warnings.warn(f"{source}: mesh {filename!r} not found; that geometry is left out", stacklevel=4)
            element.getparent().remove(element)
        else:
            outside = base_dir is not None and not resolved.is_relative_to(base_dir.resolve())
            if outside and not filename.startswith("package://"):  # a package:// name is a package's
                warnings.warn(
                    f"{source}: mesh {filename!r} lies outside the robot's folder: "
                    f"{resolved} (loaded, and embedded in --html replays)",
                    stacklevel=4,
                )
            mesh.set("filename", str(resolved))
    return etree.tostring(root, encoding="unicode")


def parse_xml(
    text: str | bytes, source: str, *, kind: str, root_tag: str, article: str = "a"
) -> etree._Element:
    """The XML root of a robot file of ``kind`` ("URDF", "MJCF"), checked; RobotLoadError if not.

    Parsed with entity resolution, DTD loading and network access off (lxml's own defaults since
    version 5, set here explicitly), and a file with a DOCTYPE is refused: a robot file needs none.
    """
    parser = etree.XMLParser(resolve_entities=False, load_dtd=False, no_network=True, huge_tree=False)
    try:
        root = etree.fromstring(text.encode() if isinstance(text, str) else text, parser)
    except etree.XMLSyntaxError as exc:
        raise RobotLoadError(f"{source}: malformed {kind} XML: {exc}") from None
    if root.getroottree().docinfo.doctype:
        raise RobotLoadError(f"{source}: {kind} files with a DOCTYPE are refused (a robot file needs none)")
    if root.tag != root_tag:
        raise RobotLoadError(
            f"{source}: not {article} {kind} file (root element <{root.tag}>, not <{root_tag}>)"
        )
    return root


def validate_urdf(text: str, source: str) -> etree._Element:
    """Parse the URDF strictly and check its structure (:mod:`virtualarm_pin.model.urdf_check`)."""
    root = parse_xml(text, source, kind="URDF", root_tag="robot")
    check_urdf(root, source)
    return root


def read_source(source: str, fixed_base: bool = False) -> tuple[str, Path | None, list[Path], str]:
    """URDF text, its folder, package folders and a display name for a robot source."""
    if source.lstrip().startswith("<"):
        return source, None, [], "<urdf string>"
    if source.startswith("erd:"):
        path, package_dirs = _erd_urdf(source[4:], fixed_base)
        return path.read_text(), path.parent, package_dirs, source
    if source in BUNDLED:
        path = bundled_urdf_dir() / f"{source}.urdf"
    else:
        path = Path(source).expanduser()
        if not path.is_file():
            hint = (
                f" (bundled models: {', '.join(BUNDLED)}; or erd:<name>)"
                if "/" not in source and not path.suffix
                else ""
            )
            raise RobotLoadError(f"URDF file {source!r} does not exist{hint}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotLoadError(f"{source}: cannot read URDF file: {exc}") from None
    parents = [path.parent.resolve(), *path.parent.resolve().parents]
    return text, path.parent.resolve(), parents, source


def _leaf_frames(model: pin.Model) -> list[str]:
    """Body frames (links) that no other frame hangs from."""
    parents = {f.parentFrame for f in model.frames}
    return [
        f.name
        for i, f in enumerate(model.frames)
        if i > 0 and f.type == pin.FrameType.BODY and i not in parents
    ]


def _frame_depth(model: pin.Model, frame_id: int) -> int:
    depth = 0
    while frame_id > 0:
        frame_id = model.frames[frame_id].parentFrame
        depth += 1
    return depth


def _locking(
    full: pin.Model, chain: set[int], lock: dict[str, float], fixed_base: bool, name: str
) -> tuple[list[int], np.ndarray, dict[str, float]]:
    """What to lock: the joint ids, the configuration they are locked at, and the locked joints.

    Locked: the joints off the kept chains, those named in ``lock`` and, with ``fixed_base``, a
    floating base (at the origin; it is not listed among the locked joints).
    """
    joint_names = list(full.names)
    for joint_name in lock:
        if joint_name not in joint_names[1:]:
            raise NameNotFound("joint", joint_name, joint_names[1:], where=f"{name}: lock")
    floating = [j for j in range(1, full.njoints) if "FreeFlyer" in full.joints[j].shortname()]
    fixed = set(floating) if fixed_base else set()
    to_lock = [j for j in range(1, full.njoints) if j not in chain or full.names[j] in lock or j in fixed]
    q_ref = pin.neutral(full)  # a free flyer's neutral: the origin
    locked: dict[str, float] = {}
    for j in to_lock:
        joint_model = full.joints[j]
        value = float(lock.get(full.names[j], 0.0))
        kind = joint_kind(joint_model)
        if kind == "continuous":
            q_ref[joint_model.idx_q : joint_model.idx_q + 2] = np.cos(value), np.sin(value)
        elif kind is not None:
            q_ref[joint_model.idx_q] = value
        if j not in fixed:
            locked[full.names[j]] = value
    return to_lock, q_ref, locked


def _pick_tips(model: pin.Model, tip: str | None, tips: Sequence[str] | None, source: str) -> list[int]:
    """Frame ids of the tips: ``tips`` (several chains) or the one of :func:`_pick_tip`."""
    if tips is None:
        return [_pick_tip(model, tip, source)]
    if tip is not None:
        raise ChainError(f"{source}: give tip or tips, not both")
    if isinstance(tips, str) or not tips or len(set(tips)) != len(tips):
        raise ChainError(f"{source}: tips must be a list of distinct frame names, got {tips!r}")
    return [_pick_tip(model, name, f"{source}: tips") for name in tips]


def _pick_tip(model: pin.Model, tip: str | None, source: str) -> int:
    """Frame id of the tip: the named frame, or the chain's end when the tree does not branch."""
    if tip is not None:
        if not model.existFrame(tip):
            raise NameNotFound("frame", tip, [f.name for f in model.frames], where=f"{source}: tip")
        return model.getFrameId(tip)
    leaves = _leaf_frames(model)
    children = np.bincount(np.array(model.parents[1:], dtype=int), minlength=model.njoints)
    if np.any(children > 1):
        raise ChainError(
            f"{source}: the robot branches (leaf links: {', '.join(leaves)}); name the end of "
            'the chain with tip = "<frame>"'
        )
    if not leaves:
        raise ChainError(f"{source}: the robot has no link to end a chain")
    deepest = max(leaves, key=lambda name: _frame_depth(model, model.getFrameId(name)))
    return model.getFrameId(deepest)


def load_robot(
    source: str,
    *,
    tip: str | None = None,
    tips: Sequence[str] | None = None,
    lock: dict[str, float] | None = None,
    gravity: np.ndarray | None = None,
    fixed_base: bool = False,
    srdf: str | None = None,
) -> Robot:
    """Load a fixed-base serial chain, or a tree of chains.

    Args:
        source: a URDF file path, a URDF string, a bundled name (``planar3``, ``planar5``) or
            ``erd:<name>`` for a model of example-robot-data.
        tip: the frame that ends the chain; needed only where the tree branches. Joints off
            the base-to-tip chain are locked at their neutral position.
        tips: instead of ``tip``, the frames that end several chains (two hands): the union
            of their base-to-tip chains is kept, the rest locked.
        lock: joint name -> position [rad or m]: more joints to lock (in the chain or not).
        gravity: world gravity [m/s^2]; default the model's own (0, 0, -9.81).
        fixed_base: load a robot with a floating base (a ``floating`` root joint, an
            example-robot-data model with a free flyer) with its base fixed at the origin.
        srdf: an SRDF file (its ``disable_collisions`` are the pairs self-collision avoidance
            leaves out); ``"erd"``: an example-robot-data model's own.

    Raises:
        RobotLoadError: missing file, malformed or invalid URDF, unknown model.
        NameNotFound: a ``tip`` or ``lock`` name the robot does not have.
        ChainError: branching without ``tip``, a floating base or a multi-DoF joint in the chain.

    """
    text, base_dir, package_dirs, name = read_source(source, fixed_base)
    root = validate_urdf(text, name)
    try:
        full = pin.buildModelFromXML(text)
    except (ValueError, RuntimeError) as exc:
        raise RobotLoadError(f"{name}: Pinocchio cannot build the model: {exc}") from None

    def geometries() -> list[pin.GeometryModel]:
        xml = absolute_meshes(root, base_dir, package_dirs, name)
        return build_geometries(
            lambda kind: pin.buildGeomFromUrdfString(full, xml, kind, package_dirs=[]), name
        )

    robot = reduce_to_chain(
        full,
        geometries,
        tip=tip,
        tips=tips,
        lock=lock,
        gravity=gravity,
        name=name,
        source=source,
        text=text,
        fixed_base=fixed_base,
    )
    return robot if srdf is None else dataclasses.replace(robot, srdf=_srdf_path(srdf, source))


def _srdf_path(srdf: str, source: str) -> str:
    """The SRDF file ``srdf`` names ("erd": that of ``source``, an example-robot-data model).

    Raises:
        RobotLoadError: no such file; "erd" for another robot or a model without an SRDF.

    """
    if srdf == "erd":
        if not source.startswith("erd:"):
            raise RobotLoadError(
                f'srdf = "erd" names an example-robot-data model\'s SRDF; {source} is not one'
            )
        from example_robot_data.robots_loader import ROBOTS

        loader = ROBOTS[source[4:]]()
        path = getattr(loader, "srdf_path", None)
        if not path:
            raise RobotLoadError(f"{source} comes without an SRDF")
        return str(Path(path).resolve())
    if not Path(srdf).is_file():
        raise RobotLoadError(f"SRDF file {srdf!r} does not exist")
    return srdf


#: [m, kg]: the farthest a joint sits from its parent, and the heaviest body, that a robot file may
#: give (a body 1e300 m away is a typo, and its mass matrix overflows).
MAX_REACH = 1e4


def _check_numbers(model: pin.Model, name: str) -> None:
    """Every placement, inertia and limit of the chain finite and meaningful; RobotLoadError if not."""
    for j in range(1, model.njoints):
        joint = model.names[j]
        inertia = model.inertias[j]
        values = np.concatenate([[inertia.mass], inertia.lever, np.ravel(inertia.inertia)])
        if not np.all(np.isfinite(values)) or inertia.mass < 0:
            raise RobotLoadError(
                f"{name}: the body moved by joint {joint!r} has a non-finite or negative inertia"
            )
        if not np.all(np.isfinite(model.jointPlacements[j].homogeneous)):
            raise RobotLoadError(f"{name}: joint {joint!r} has a non-finite origin")
        reach = float(np.linalg.norm(model.jointPlacements[j].translation))
        if reach > MAX_REACH or max(abs(inertia.mass), np.abs(inertia.lever).max()) > MAX_REACH:
            raise RobotLoadError(
                f"{name}: joint {joint!r} (its body) sits {max(reach, np.abs(inertia.lever).max()):.3g} m "
                f"from its parent or carries {inertia.mass:.3g} kg: more than {MAX_REACH:.0e} (a unit slip?)"
            )
        idx = model.joints[j].idx_q
        lower, upper = model.lowerPositionLimit[idx], model.upperPositionLimit[idx]
        if model.joints[j].nq == 1 and not lower <= upper:
            raise RobotLoadError(
                f"{name}: joint {joint!r} has its lower limit {lower:g} above its upper {upper:g}"
            )
    for frame in model.frames:
        if not np.all(np.isfinite(frame.placement.homogeneous)):
            raise RobotLoadError(f"{name}: frame {frame.name!r} has a non-finite placement")
    mass = pin.crba(model, model.createData(), pin.neutral(model))
    mass = np.triu(mass) + np.triu(mass, 1).T
    if not np.all(np.isfinite(mass)):
        raise RobotLoadError(f"{name}: the mass matrix is not finite (an inertia or a placement too large)")
    if np.linalg.eigvalsh(mass).min() <= 1e-12 * max(np.abs(mass).max(), 1e-300):
        weakest = model.names[int(np.argmin(np.diag(mass))) + 1]
        raise RobotLoadError(f"{name}: the mass matrix is singular (joint {weakest!r} moves no inertia)")


def build_geometries(
    build: Callable[[pin.GeometryType], pin.GeometryModel], name: str
) -> list[pin.GeometryModel]:
    """[visual, collision] from ``build(kind)``; one that fails is left out with a warning."""
    out = []
    for kind in (pin.GeometryType.VISUAL, pin.GeometryType.COLLISION):
        try:
            out.append(build(kind))
        except (ValueError, RuntimeError) as exc:
            warnings.warn(f"{name}: geometry left out: {exc}", stacklevel=3)
            out.append(pin.GeometryModel())
    return out


def reduce_to_chain(
    full: pin.Model,
    geometries: Callable[[], list[pin.GeometryModel]],
    *,
    tip: str | None,
    lock: dict[str, float] | None,
    gravity: np.ndarray | None,
    name: str,
    source: str,
    text: str,
    mjcf_path: str | None = None,
    tips: Sequence[str] | None = None,
    fixed_base: bool = False,
) -> Robot:
    """The base-to-tip chain(s) of a full model (URDF or MJCF): the rest locked, the joints checked.

    Args:
        full: the model as the file describes it.
        geometries: builds its visual and collision models (called when first asked for).
        tip: as for :func:`load_robot`.
        tips: as for :func:`load_robot`.
        lock: as for :func:`load_robot`.
        fixed_base: as for :func:`load_robot`: a floating joint is locked at the origin.
        gravity: as for :func:`load_robot`.
        name: the source's display name (messages).
        source: what it was loaded from.
        text: the file's text (result files carry it).
        mjcf_path: the file of an MJCF robot.

    """
    tip_ids = _pick_tips(full, tip, tips, name)
    chain = set()
    for tip_id in tip_ids:
        joint = full.frames[tip_id].parentJoint
        while joint > 0:
            chain.add(joint)
            joint = full.parents[joint]
    to_lock, q_ref, locked = _locking(full, chain, dict(lock or {}), fixed_base, name)
    try:
        model = pin.buildReducedModel(full, to_lock, q_ref) if to_lock else full
    except ValueError as exc:  # e.g. a joint and a link of the same name (Pinocchio's lookup)
        raise RobotLoadError(f"{name}: Pinocchio cannot lock the joints off the chain: {exc}") from None
    if model.nv == 0:
        raise ChainError(f"{name}: no movable joint is left in the chain")
    _check_numbers(model, name)

    kinds = []
    for j in range(1, model.njoints):
        kind = joint_kind(model.joints[j])
        if kind is None:
            floats = "FreeFlyer" in model.joints[j].shortname()
            what = "a floating base" if floats else "a multi-DoF joint"
            raise ChainError(
                f"{name}: joint {model.names[j]!r} is {what} ({model.joints[j].shortname()}); "
                "only revolute, continuous and prismatic joints are supported"
                + ("; fixed_base = true fixes it at the origin" if floats else "")
            )
        if model.parents[j] != j - 1 and len(tip_ids) == 1:
            raise ChainError(f"{name}: joints do not form a serial chain at {model.names[j]!r}")
        kinds.append(kind)
    if gravity is not None:
        model.gravity.linear = np.asarray(gravity, dtype=float)
    return Robot(
        model=model,
        geometry=Geometry(geometries, full, to_lock, q_ref),
        joint_names=tuple(model.names[1:]),
        joint_kinds=tuple(kinds),
        tip=full.frames[tip_ids[0]].name,
        tips=tuple(full.frames[t].name for t in tip_ids),
        source=source if name != "<urdf string>" else name,
        urdf_text=text,
        locked=locked,
        mjcf_path=mjcf_path,
        fixed_base=fixed_base,
    )
