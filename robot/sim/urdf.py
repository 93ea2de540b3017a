"""The Panda URDF from pybullet_data with its hand replaced by the project's fin-ray gripper.

The arm links come unchanged from pybullet_data; the hand, both fingers and the tcp are built
from core.gripper (the geometry the planner uses), so planner and simulator share one source.
The hand link's frame is the tcp frame; the F/T sensor sits on the fixed flange-hand joint.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pybullet_data

from core.config import GripperConfig
from core.gripper import HAND_YAW, FinRayGripper
from robot.sim.cache import write_atomic

#: pybullet's collision margin on convex meshes, metres (robot/sim/world.py shrinks objects by it)
CONVEX_MARGIN = 0.001

HAND_MASS = 0.73
FINGER_MASS = 0.05


def _arm_part(data: Path) -> str:
    text = (data / "franka_panda" / "panda.urdf").read_text()
    cut = text.index('<joint name="panda_hand_joint"')
    meshes = (data / "franka_panda").as_posix()
    return re.sub(r'filename="package://', f'filename="{meshes}/', text[:cut])


def _inertial(mass: float, center: np.ndarray, size: np.ndarray) -> str:
    # box inertia about the centre; the real values matter little under position control
    i = mass / 12.0 * np.array([size[1] ** 2 + size[2] ** 2, size[0] ** 2 + size[2] ** 2, size[0] ** 2 + size[1] ** 2])
    x, y, z = center
    return (
        f'<inertial><origin xyz="{x} {y} {z}" rpy="0 0 0"/><mass value="{mass}"/>'
        f'<inertia ixx="{i[0]}" ixy="0" ixz="0" iyy="{i[1]}" iyz="0" izz="{i[2]}"/></inertial>'
    )


def _mesh_link(name: str, mesh_file: Path, mass: float, bounds: np.ndarray, contact: str, rgba: str) -> str:
    center, size = bounds.mean(axis=0), bounds[1] - bounds[0]
    geometry = f'<geometry><mesh filename="{mesh_file.as_posix()}"/></geometry>'
    return (
        f'<link name="{name}">{contact}{_inertial(mass, center, size)}'
        f'<visual>{geometry}<material name="{name}_mat"><color rgba="{rgba}"/></material></visual>'
        f"<collision>{geometry}</collision></link>"
    )


def build_panda_urdf(gripper: GripperConfig, finger_friction: float, spinning_friction: float, cache_dir: Path) -> Path:
    """Write (once per gripper geometry) and return the path of the fin-ray Panda URDF."""
    hand = FinRayGripper(gripper)
    key = hashlib.sha1(f"{gripper.model_dump_json()}|{finger_friction}|{spinning_friction}|v5".encode()).hexdigest()[
        :12
    ]
    out = cache_dir / f"panda_finray_{key}"
    urdf = out / "panda_finray.urdf"
    if urdf.exists():
        return urdf
    palm = hand.palm_mesh()
    write_atomic(out / "palm.obj", palm.export)
    # the pads sit CONVEX_MARGIN outward: pybullet's collision margin puts the contact surface back at q
    fingers = {side: hand.finger_mesh(2 * CONVEX_MARGIN, side) for side in (+1, -1)}
    for side, mesh in fingers.items():
        write_atomic(out / f"finger_{'left' if side > 0 else 'right'}.obj", mesh.export)
    # fin-ray compliance: soft pad contacts; friction anchors hold what the pads touch still (the
    # gripper turns them off while its grasp constraint holds a part: see SimGripper.grasp)
    pad = (
        f'<contact><friction_anchor/><lateral_friction value="{finger_friction}"/>'
        f'<spinning_friction value="{spinning_friction}"/>'
        '<stiffness value="30000.0"/><damping value="1000.0"/></contact>'
    )
    half = gripper.max_opening / 2
    parts = [
        _arm_part(Path(pybullet_data.getDataPath())),
        f'<joint name="panda_hand_joint" type="fixed"><parent link="panda_link8"/><child link="panda_hand"/>'
        f'<origin rpy="0 0 {HAND_YAW}" xyz="0 0 {hand.flange_to_tcp}"/></joint>',
        _mesh_link("panda_hand", out / "palm.obj", HAND_MASS, np.asarray(palm.bounds), "", "0.9 0.9 0.9 1"),
    ]
    for side, name in ((+1, "left"), (-1, "right")):
        link = f"panda_{name}finger"
        parts.append(
            _mesh_link(
                link, out / f"finger_{name}.obj", FINGER_MASS, np.asarray(fingers[side].bounds), pad, "0.2 0.4 0.9 1"
            )
        )
        parts.append(
            f'<joint name="panda_finger_joint_{name}" type="prismatic"><parent link="panda_hand"/>'
            f'<child link="{link}"/><origin rpy="0 0 0" xyz="0 0 0"/><axis xyz="0 {side} 0"/>'
            f'<limit effort="{gripper.grasp_force * 2}" lower="0.0" upper="{half}" velocity="0.1"/></joint>'
        )
    parts.append("</robot>\n")
    text = "\n".join(parts)
    # written last: a URDF on disk means its meshes are complete
    return write_atomic(urdf, lambda tmp: tmp.write_text(text))
