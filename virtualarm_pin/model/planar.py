"""URDF text of planar serial arms: the paper's Tables 1 and 2, and chains of any length.

Every joint turns about its own z axis (all axes parallel), so the arm moves in the world x-y
plane; joint angles are relative (each measured from the previous link). Link ``i`` is a thin
rod along its own x axis, moved by ``joint<i>``; the frame ``tip`` sits at the end of the last
link. Gravity acts along -z by default, i.e. along the joint axes, as in the paper.
"""

from __future__ import annotations

from collections.abc import Sequence

from virtualarm_pin.exceptions import ParameterError

#: Joint range [rad] wide enough never to bind in a goal-reaching run (the paper's runs turn
#: joint 3 past -pi); Pinocchio's ABA does not enforce limits, they only validate inputs.
JOINT_RANGE = 31.4159


def planar_urdf(
    name: str,
    *,
    lengths: Sequence[float],
    masses: Sequence[float],
    com: Sequence[float] | None = None,
    inertia: Sequence[float] | None = None,
    radius: float = 0.03,
) -> str:
    """Return the URDF text of a planar arm.

    Args:
        name: robot name.
        lengths: link lengths [m].
        masses: link masses [kg].
        com: distance of each centre of mass from its joint [m]; default: mid-link.
        inertia: moment of inertia of each link about its centre of mass, z axis [kg m^2];
            default: a thin rod, m L^2 / 12.
        radius: radius of the visual cylinders [m].

    """
    n = len(lengths)
    if len(masses) != n:
        raise ParameterError("masses", f"{n} lengths but {len(masses)} masses")
    com = [length / 2 for length in lengths] if com is None else list(com)
    inertia = [m * length**2 / 12 for m, length in zip(masses, lengths)] if inertia is None else list(inertia)
    lines = [
        '<?xml version="1.0"?>',
        f'<robot name="{name}">',
        '  <material name="base_grey"><color rgba="0.3 0.3 0.3 1"/></material>',
        '  <material name="link_blue"><color rgba="0.2 0.4 0.8 1"/></material>',
        '  <link name="base">',
        '    <visual><geometry><box size="0.1 0.1 0.05"/></geometry><material name="base_grey"/></visual>',
        "  </link>",
    ]
    parent, offset = "base", 0.0
    for i in range(n):
        link, length = f"link{i + 1}", lengths[i]
        izz = inertia[i]
        ixx = max(izz * 1e-3, 1e-9)  # thin rod: tiny inertia about its own axis
        lines += [
            f'  <joint name="joint{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/><child link="{link}"/>',
            f'    <origin xyz="{offset:.9g} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>',
            f'    <limit lower="{-JOINT_RANGE}" upper="{JOINT_RANGE}" effort="1000" velocity="100"/>',
            "  </joint>",
            f'  <link name="{link}">',
            "    <inertial>",
            f'      <origin xyz="{com[i]:.9g} 0 0" rpy="0 0 0"/><mass value="{masses[i]:.9g}"/>',
            f'      <inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{izz:.9g}" iyz="0" izz="{izz:.9g}"/>',
            "    </inertial>",
            "    <visual>",
            f'      <origin xyz="{length / 2:.9g} 0 0" rpy="0 1.5707963267948966 0"/>',
            f'      <geometry><cylinder radius="{radius:.9g}" length="{length:.9g}"/></geometry>',
            '      <material name="link_blue"/>',
            "    </visual>",
            "  </link>",
        ]
        parent, offset = link, length
    lines += [
        '  <joint name="tip_joint" type="fixed">',
        f'    <parent link="{parent}"/><child link="tip"/>',
        f'    <origin xyz="{offset:.9g} 0 0" rpy="0 0 0"/>',
        "  </joint>",
        '  <link name="tip"/>',
        "</robot>",
        "",
    ]
    return "\n".join(lines)


def planar3_urdf() -> str:
    """The paper's three-joint arm (Table 1)."""
    return planar_urdf(
        "planar3",
        lengths=[0.8, 1.5, 0.5],
        masses=[1.0, 1.2, 0.5],
        com=[0.4, 0.75, 0.25],
        inertia=[0.053333, 0.225, 0.0104166],
    )


def planar_n_urdf(n: int) -> str:
    """A chain of ``n`` identical links of the paper's five-joint arm (Table 2)."""
    return planar_urdf(
        f"planar{n}",
        lengths=[0.4] * n,
        masses=[1.0] * n,
        com=[0.2] * n,
        inertia=[0.013333] * n,
    )
