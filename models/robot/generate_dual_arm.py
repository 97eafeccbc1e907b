"""Writes dual_arm.urdf: the 16-DOF dual-arm robot of the target scene.

Run ``python models/robot/generate_dual_arm.py`` after changing a dimension; the URDF is the
shipped artefact (Drake and Pinocchio both load it), this script only keeps its numbers
consistent (inertias follow from the primitive shapes and masses).

Layout (world frame, metres): a pedestal at the origin, the robot faces +x. Torso yaw (about z)
at z = 0.75, torso pitch (about y) 0.15 above it. Each arm is a Kuka-like 7-DOF chain
(z, y, z, y, z, y, z) mounted at the shoulder (0, +-0.24, 1.30) hanging down in its zero
configuration; the left arm is on +y. Upper arm 0.45 m, forearm 0.42 m, wrist to tool
point 0.22 m. Each ``<side>_tool`` link (fixed joint) is the point where the rope end is held;
its +z axis points out of the gripper.
"""

from __future__ import annotations

import math
from pathlib import Path

PI = math.pi

# (name suffix, axis in the parent link frame, offset of this joint from the previous one
#  along the link's z, lower, upper [rad], velocity [rad/s], effort [N m], link length, radius,
#  mass [kg])
ARM = [
    ("1", "0 0 1", 0.00, -170, 170, 1.5, 300, 0.10, 0.065, 3.0),
    ("2", "0 1 0", 0.10, -120, 120, 1.5, 300, 0.22, 0.065, 3.5),
    ("3", "0 0 1", 0.22, -170, 170, 1.7, 150, 0.23, 0.060, 3.0),
    ("4", "0 1 0", 0.23, -120, 120, 1.7, 150, 0.21, 0.055, 2.5),
    ("5", "0 0 1", 0.21, -170, 170, 2.2, 80, 0.21, 0.050, 2.0),
    ("6", "0 1 0", 0.21, -120, 120, 2.3, 40, 0.08, 0.045, 1.2),
    ("7", "0 0 1", 0.08, -175, 175, 2.3, 40, 0.06, 0.040, 0.6),
]
TOOL_OFFSET = 0.14  # joint 7 to the tool point, along link 7's z
SHOULDER_Y = 0.24
SHOULDER_Z = 0.40  # above the torso pitch joint
# The arms hang down from the shoulders in their zero configuration (mount z = -z world).
MOUNT_RPY = f"{PI:.6f} 0 0"


def _cyl_inertia(m, r, h):
    ixx = m * (3 * r * r + h * h) / 12.0
    return ixx, ixx, m * r * r / 2.0


def _box_inertia(m, a, b, c):
    return m * (b * b + c * c) / 12.0, m * (a * a + c * c) / 12.0, m * (a * a + b * b) / 12.0


def _inertial(m, com_z, ixx, iyy, izz):
    return (
        f'    <inertial>\n      <origin xyz="0 0 {com_z:.4f}" rpy="0 0 0"/>\n'
        f'      <mass value="{m:.4f}"/>\n'
        f'      <inertia ixx="{ixx:.6f}" ixy="0" ixz="0" iyy="{iyy:.6f}" iyz="0"'
        f' izz="{izz:.6f}"/>\n'
        f"    </inertial>\n"
    )


def _geometry(kind, shape, xyz, material=None):
    mat = f'      <material name="{material}"/>\n' if material and kind == "visual" else ""
    return (
        f"    <{kind}>\n      <origin xyz=\"{xyz}\" rpy=\"0 0 0\"/>\n"
        f"      <geometry>{shape}</geometry>\n{mat}    </{kind}>\n"
    )


def _cylinder_link(name, length, radius, mass, material, collision_length=None):
    ixx, iyy, izz = _cyl_inertia(mass, radius, max(length, 2 * radius))
    clen = length if collision_length is None else collision_length
    text = f'  <link name="{name}">\n' + _inertial(mass, length / 2, ixx, iyy, izz)
    text += _geometry(
        "visual", f'<cylinder radius="{radius}" length="{length}"/>', f"0 0 {length / 2:.4f}",
        material,
    )
    # Collision cylinders are a little shorter than the links so that neighbours two joints
    # apart do not touch at the joints; self-collision inside an arm is filtered anyway.
    text += _geometry(
        "collision", f'<cylinder radius="{radius}" length="{clen:.4f}"/>', f"0 0 {length / 2:.4f}"
    )
    # A sphere at each joint makes the arm look articulated and covers the joint in collision.
    text += _geometry("visual", f'<sphere radius="{radius * 1.05:.4f}"/>', "0 0 0", material)
    return text + "  </link>\n"


def _joint(name, kind, parent, child, xyz, rpy="0 0 0", axis=None, limit=None):
    text = f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n'
    text += f'    <child link="{child}"/>\n    <origin xyz="{xyz}" rpy="{rpy}"/>\n'
    if axis is not None:
        text += f'    <axis xyz="{axis}"/>\n'
    if limit is not None:
        lo, hi, vel, eff = limit
        text += (
            f'    <limit lower="{math.radians(lo):.6f}" upper="{math.radians(hi):.6f}" '
            f'velocity="{vel}" effort="{eff}"/>\n'
            '    <dynamics damping="0.5" friction="0.0"/>\n'
        )
    return text + "  </joint>\n"


def _transmission(joint):
    return (
        f'  <transmission name="{joint}_transmission">\n'
        "    <type>transmission_interface/SimpleTransmission</type>\n"
        f'    <joint name="{joint}">\n'
        "      <hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface>\n"
        "    </joint>\n"
        f'    <actuator name="{joint}_actuator">\n'
        "      <mechanicalReduction>1</mechanicalReduction>\n"
        "    </actuator>\n"
        "  </transmission>\n"
    )


def _arm(side, sign):
    text = ""
    joints = []
    parent = "torso"
    # Hanging down: the mount frame's z points to -z world (rotation by pi about x).
    xyz = f"0 {sign * SHOULDER_Y} {SHOULDER_Z}"
    rpy = MOUNT_RPY
    # Left arm ivory, right arm blue: neither is near the rope's orange (rope.model.ROPE_COLOR),
    # which an orange left arm matched in the target scene's replays (tests/rope/test_robot.py).
    material = "ivory" if side == "left" else "blue"
    for i, (suffix, axis, offset, lo, hi, vel, eff, length, radius, mass) in enumerate(ARM):
        link = f"{side}_link_{suffix}"
        joint = f"{side}_joint_{suffix}"
        if i > 0:
            xyz, rpy = f"0 0 {offset}", "0 0 0"
        text += _joint(joint, "revolute", parent, link, xyz, rpy, axis, (lo, hi, vel, eff))
        collision_length = max(length - 2.2 * radius, 0.02)
        text += _cylinder_link(link, length, radius, mass, material, collision_length)
        joints.append(joint)
        parent = link
    # Gripper: a palm box and two fingers on link 7, ending at the tool point.
    palm = (
        '  <link name="{side}_gripper">\n'
        + _inertial(0.4, 0.03, *_box_inertia(0.4, 0.08, 0.10, 0.04))
        + _geometry("visual", '<box size="0.08 0.10 0.04"/>', "0 0 0.02", "grey")
        + _geometry("collision", '<box size="0.08 0.10 0.04"/>', "0 0 0.02")
        + _geometry("visual", '<box size="0.015 0.012 0.07"/>', "0 0.035 0.075", "grey")
        + _geometry("visual", '<box size="0.015 0.012 0.07"/>', "0 -0.035 0.075", "grey")
        + _geometry("collision", '<box size="0.015 0.012 0.07"/>', "0 0.035 0.075")
        + _geometry("collision", '<box size="0.015 0.012 0.07"/>', "0 -0.035 0.075")
        + "  </link>\n"
    ).format(side=side)
    text += _joint(f"{side}_gripper_mount", "fixed", f"{side}_link_7", f"{side}_gripper",
                   "0 0 0.06")
    text += palm
    text += _joint(f"{side}_tool_joint", "fixed", f"{side}_link_7", f"{side}_tool",
                   f"0 0 {TOOL_OFFSET}")
    text += f'  <link name="{side}_tool">\n' + _inertial(0.01, 0.0, 1e-6, 1e-6, 1e-6)
    text += "  </link>\n"
    return text, joints


def build() -> str:
    out = ['<?xml version="1.0"?>\n',
           "<!-- Generated by generate_dual_arm.py; edit that script, not this file. -->\n",
           '<robot name="dual_arm" xmlns:drake="http://drake.mit.edu">\n',
           '  <material name="ivory"><color rgba="0.86 0.84 0.76 1"/></material>\n',
           '  <material name="blue"><color rgba="0.25 0.45 0.85 1"/></material>\n',
           '  <material name="grey"><color rgba="0.55 0.55 0.58 1"/></material>\n',
           '  <material name="dark"><color rgba="0.25 0.25 0.28 1"/></material>\n',
           '  <link name="world"/>\n']
    out.append(_joint("world_to_base", "fixed", "world", "base", "0 0 0"))
    out.append(
        '  <link name="base">\n'
        + _inertial(30.0, 0.375, *_cyl_inertia(30.0, 0.15, 0.75))
        + _geometry("visual", '<cylinder radius="0.15" length="0.75"/>', "0 0 0.375", "dark")
        + _geometry("collision", '<cylinder radius="0.15" length="0.75"/>', "0 0 0.375")
        + "  </link>\n"
    )
    joints = ["torso_yaw", "torso_pitch"]
    out.append(_joint("torso_yaw", "revolute", "base", "torso_yaw_link", "0 0 0.75",
                      axis="0 0 1", limit=(-90, 90, 1.0, 500)))
    out.append(
        '  <link name="torso_yaw_link">\n'
        + _inertial(5.0, 0.075, *_cyl_inertia(5.0, 0.12, 0.15))
        + _geometry("visual", '<cylinder radius="0.12" length="0.15"/>', "0 0 0.075", "dark")
        + "  </link>\n"
    )
    out.append(_joint("torso_pitch", "revolute", "torso_yaw_link", "torso", "0 0 0.15",
                      axis="0 1 0", limit=(-20, 45, 1.0, 500)))
    out.append(
        '  <link name="torso">\n'
        + _inertial(15.0, 0.25, *_box_inertia(15.0, 0.22, 0.36, 0.50))
        + _geometry("visual", '<box size="0.22 0.36 0.50"/>', "0 0 0.25", "grey")
        + _geometry("collision", '<box size="0.22 0.36 0.44"/>', "0 0 0.25")
        + _geometry("visual", '<sphere radius="0.09"/>', "0 0 0.58", "dark")
        + _geometry("collision", '<sphere radius="0.09"/>', "0 0 0.58")
        + "  </link>\n"
    )
    for side, sign in (("left", 1), ("right", -1)):
        text, arm_joints = _arm(side, sign)
        out.append(text)
        joints += arm_joints
    for joint in joints:
        out.append(_transmission(joint))
    # Each arm is one rigid chain for collision purposes: links of the same arm (and the
    # torso next to the shoulders) cannot meet in a useful configuration, and letting them
    # touch would only inject contact forces into the PD tracking.
    for side in ("left", "right"):
        members = "".join(
            f'    <drake:member link="{side}_link_{s}"/>\n' for s in "1234567"
        ) + f'    <drake:member link="{side}_gripper"/>\n'
        out.append(
            f'  <drake:collision_filter_group name="{side}_arm">\n{members}'
            f'    <drake:ignored_collision_filter_group name="{side}_arm"/>\n'
            "  </drake:collision_filter_group>\n"
        )
    out.append(
        '  <drake:collision_filter_group name="trunk">\n'
        '    <drake:member link="base"/>\n    <drake:member link="torso_yaw_link"/>\n'
        '    <drake:member link="torso"/>\n'
        '    <drake:member link="left_link_1"/>\n    <drake:member link="left_link_2"/>\n'
        '    <drake:member link="right_link_1"/>\n    <drake:member link="right_link_2"/>\n'
        '    <drake:ignored_collision_filter_group name="trunk"/>\n'
        "  </drake:collision_filter_group>\n"
    )
    out.append("</robot>\n")
    return "".join(out)


if __name__ == "__main__":
    target = Path(__file__).resolve().parent / "dual_arm.urdf"
    target.write_text(build())
    print(f"wrote {target}")
