"""Generate the arm's URDF and SRDF from the DH table in :mod:`dynarm.arm`.

URDF link ``link{i}`` is DH frame ``i-1`` turned by ``theta_i`` about its z axis, so every
joint turns about its own z and the constant part of the DH transform,
``Tz(d) Tx(a) Rx(alpha)`` (then the next joint's ``Rz(offset)``), is the next joint's
origin. In that frame link ``i``'s legs are ``(0,0,0)->(0,0,d_i)->(a_i,0,d_i)``: one
capsule each (:data:`dynarm.arm.CAPSULES`). A fixed ``tcp`` link sits at DH frame 6.

Visual elements are written only on request: SAPIEN creates a render object for every
``<visual>`` it parses, which fails on a machine without a render device.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from dynarm import arm

ROBOT_NAME = "dynarm"
LINK_NAMES = ("base_link",) + tuple(f"link{i}" for i in range(1, 7)) + ("tcp",)
JOINT_NAMES = tuple(f"joint{i}" for i in range(1, 7))
DENSITY = 1500.0  # kg/m^3: light-alloy links; only matters for the drive's tracking


def _rpy(R: np.ndarray) -> str:
    # URDF rpy = fixed-axis roll, pitch, yaw: R = Rz(y) Ry(p) Rx(r) = scipy's extrinsic "xyz".
    # Quarter turns hit gimbal lock; scipy then still returns a valid decomposition.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        r, p, y = Rotation.from_matrix(R).as_euler("xyz")
    return f"{r:.12g} {p:.12g} {y:.12g}"


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _capsule_xml(cap: arm.Capsule, tag: str) -> str:
    p0, p1 = np.array(cap.p0), np.array(cap.p1)
    centre = (p0 + p1) / 2
    axis = (p1 - p0) / cap.length
    # URDF capsules lie along z: turn z onto the leg's axis (legs are along z or x).
    rpy = "0 0 0" if abs(axis[2]) > 0.5 else f"0 {math.copysign(math.pi / 2, axis[0]):.12g} 0"
    return (
        f'    <{tag}>\n      <origin xyz="{centre[0]:.12g} {centre[1]:.12g} {centre[2]:.12g}" rpy="{rpy}"/>\n'
        f'      <geometry><capsule radius="{cap.radius}" length="{cap.length:.12g}"/></geometry>\n    </{tag}>\n'
    )


def _sphere_xml(radius: float, tag: str) -> str:
    return f'    <{tag}>\n      <origin xyz="0 0 0"/>\n      <geometry><sphere radius="{radius}"/></geometry>\n    </{tag}>\n'


def _inertial_xml(caps: list[arm.Capsule], sphere: float | None) -> str:
    # Solid-cylinder approximation of the link's capsules, lumped at their mean centre.
    if not caps:
        m = DENSITY * 4 / 3 * math.pi * (sphere or 0.05) ** 3
        i = 0.4 * m * (sphere or 0.05) ** 2
        return f'    <inertial><origin xyz="0 0 0"/><mass value="{m:.6g}"/><inertia ixx="{i:.6g}" iyy="{i:.6g}" izz="{i:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>\n'
    m = sum(DENSITY * math.pi * c.radius**2 * c.length for c in caps)
    centre = np.mean([(np.array(c.p0) + np.array(c.p1)) / 2 for c in caps], axis=0)
    L = max(c.length for c in caps)
    r = max(c.radius for c in caps)
    i_long = m * (3 * r**2 + L**2) / 12
    i_ax = m * r**2 / 2
    return (
        f'    <inertial><origin xyz="{centre[0]:.6g} {centre[1]:.6g} {centre[2]:.6g}"/><mass value="{m:.6g}"/>'
        f'<inertia ixx="{i_long:.6g}" iyy="{i_long:.6g}" izz="{max(i_ax, i_long):.6g}" ixy="0" ixz="0" iyz="0"/></inertial>\n'
    )


def urdf_text(with_visuals: bool = False) -> str:
    """The arm's URDF: collision capsules, inertials, joint limits; visuals optional."""
    tags = ("collision", "visual") if with_visuals else ("collision",)
    out = [f'<?xml version="1.0"?>\n<robot name="{ROBOT_NAME}">\n']
    # Base: the pedestal below the shoulder. No collision: PhysX reports no contact between
    # a fixed root and kinematic/static actors anyway.
    out.append('  <link name="base_link">\n')
    out.append('    <inertial><origin xyz="0 0 -0.2"/><mass value="20"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>\n')
    if with_visuals:
        out.append('    <visual>\n      <origin xyz="0 0 -0.25"/>\n      <geometry><cylinder radius="0.12" length="0.4"/></geometry>\n    </visual>\n')
    out.append("  </link>\n")
    for i in range(1, 7):
        caps = [c for c in arm.CAPSULES if c.link == i]
        sphere = arm.SHOULDER_RADIUS if i == 1 else None
        out.append(f'  <link name="link{i}">\n')
        out.append(_inertial_xml(caps, sphere))
        for tag in tags:
            for c in caps:
                out.append(_capsule_xml(c, tag))
            if sphere:
                out.append(_sphere_xml(sphere, tag))
        out.append("  </link>\n")
    out.append('  <link name="tcp">\n    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial>\n  </link>\n')

    # Joint i's origin, in link{i-1}'s frame: the constant part of DH row i-1, then Rz(offset_i).
    for i in range(1, 8):
        if i == 1:
            xyz, R = np.zeros(3), _rz(arm.DH[0][0])
        else:
            _, d, a, alpha, *_ = arm.DH[i - 2]
            off = arm.DH[i - 1][0] if i <= 6 else 0.0
            xyz, R = np.array([a, 0.0, d]), _rx(alpha) @ _rz(off)
        parent = "base_link" if i == 1 else f"link{i - 1}"
        origin = f'<origin xyz="{xyz[0]:.12g} {xyz[1]:.12g} {xyz[2]:.12g}" rpy="{_rpy(R)}"/>'
        if i <= 6:
            lo, hi = arm.DH[i - 1][4], arm.DH[i - 1][5]
            out.append(
                f'  <joint name="joint{i}" type="revolute">\n    <parent link="{parent}"/><child link="link{i}"/>\n'
                f'    {origin}\n    <axis xyz="0 0 1"/>\n'
                f'    <limit lower="{lo:.12g}" upper="{hi:.12g}" effort="1000" velocity="3.0"/>\n  </joint>\n'
            )
        else:
            out.append(f'  <joint name="tcp_joint" type="fixed">\n    <parent link="link6"/><child link="tcp"/>\n    {origin}\n  </joint>\n')
    out.append("</robot>\n")
    return "".join(out)


def srdf_text() -> str:
    """Self-collision is outside the paper's task: disable every arm link pair.

    reason="Default" is required: SAPIEN's SRDF parser ignores any other reason.
    """
    links = LINK_NAMES
    pairs = [(a, b) for k, a in enumerate(links) for b in links[k + 1 :]]
    body = "".join(f'  <disable_collisions link1="{a}" link2="{b}" reason="Default"/>\n' for a, b in pairs)
    return f'<?xml version="1.0"?>\n<robot name="{ROBOT_NAME}">\n{body}</robot>\n'


def write_urdf(with_visuals: bool = False, directory: str | os.PathLike | None = None) -> Path:
    """Write URDF + SRDF (same stem, so SAPIEN finds the SRDF) and return the URDF path.

    Files are named by a hash of their content, so concurrent processes never clash and
    a changed DH table never reuses a stale file.
    """
    urdf, srdf = urdf_text(with_visuals), srdf_text()
    digest = hashlib.sha1((urdf + srdf).encode()).hexdigest()[:12]
    root = Path(directory) if directory else Path(tempfile.gettempdir()) / f"dynarm-urdf-{os.getuid()}"
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"{ROBOT_NAME}-{digest}.urdf"
    if not path.exists():
        for p, text in ((path.with_suffix(".srdf"), srdf), (path, urdf)):
            tmp = p.with_name(f".{p.name}.{os.getpid()}")
            tmp.write_text(text)
            os.replace(tmp, p)  # atomic: readers never see a half-written file
    return path
