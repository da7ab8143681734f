"""Model files of the cell, generated: the amtec r7 from the DH parameters of
:mod:`optiguide.kinematics`, the slide with its cameras from :mod:`optiguide.cell`.

``scripts/generate_models.py`` writes them to ``models/``; a test checks that the
committed files equal what this module generates, so the models and the kinematics (or
the camera poses of Table 6.2) cannot drift apart.

Frames. URDF joints rotate *after* their fixed origin, DH joints (eq. 5.2) rotate
*before* their fixed part, so link i's URDF frame L_i is DH frame i-1 turned by the
joint: ``X_{B,L_i} = X_{B,i-1} Rz(theta_i)``. Joint i's origin therefore carries the
fixed part of DH row i-1, ``Tz(d_{i-1}) Tx(a_{i-1}) Rx(alpha_{i-1})``, and the constant
``Rz(theta_offset_i)``; its axis is ``(0, 0, joint_sign_i)``. A fixed joint adds the
fixed part of row 7: the end-effector frame E (DH frame 7) is the link ``ee``.

Geometry. PowerCube-like: one cube module per joint (edge 110, 90, 70 mm from the
shoulder to the wrist, after the PR-110/090/070 sizes), tubes along the links, a flange
disc at E. **Masses and inertias are estimates** (solid boxes of the stated masses, module masses after the PowerCube catalogue's order of magnitude); no
measured values exist in the seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optiguide.cell import camera_poses_in_object, tetrahedron_diodes
from optiguide.kinematics import AMTEC_R7, NUM_JOINTS, DHParameters
from optiguide.powercube.limits import MAX_VELOCITY

# Per joint: module cube edge [m], link mass [kg] (estimates, see module docstring).
MODULE_EDGE = (0.110, 0.110, 0.090, 0.090, 0.070, 0.070, 0.070)
LINK_MASS = (4.0, 3.5, 3.0, 2.5, 2.0, 1.5, 1.0)
TUBE_RADIUS = 0.035
DIODE_RADIUS = 0.004
# Peak torque per module [N m] (estimate; the URDF's effort limit).
MAX_TORQUE = (150.0, 150.0, 80.0, 80.0, 25.0, 25.0, 10.0)


@dataclass(frozen=True)
class _Link:
    name: str
    mass: float
    center_of_mass: tuple[float, float, float]
    inertia: tuple[float, float, float]  # principal, about the centre of mass
    visuals: tuple[str, ...]


def _box_inertia(mass, x, y, z):
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)


def _num(value: float) -> str:
    """Shortest text that reads back as the same double (repr), 0 for tiny values."""
    return repr(float(value)) if abs(value) > 1e-15 else "0"


def _fmt(values) -> str:
    return " ".join(_num(v) for v in values)


def _rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """URDF rpy (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-12:
        return math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def _fixed_part(d, a, alpha) -> np.ndarray:
    """Tz(d) Tx(a) Rx(alpha)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, sa, ca, d], [0, 0, 0, 1.0]])


def _rot_z(angle) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _origin(X) -> str:
    return f'<origin xyz="{_fmt(X[:3, 3])}" rpy="{_fmt(_rpy_of(X[:3, :3]))}"/>'


def _material(name) -> str:
    colours = {
        "module": "0.25 0.3 0.4 1",
        "tube": "0.75 0.75 0.78 1",
        "flange": "0.2 0.2 0.2 1",
        "diode": "0.45 0.05 0.05 1",
        "rail": "0.6 0.6 0.55 1",
        "carriage": "0.85 0.55 0.2 1",
        "camera": "0.1 0.1 0.12 1",
        "lens": "0.3 0.5 0.8 1",
    }
    return f'<material name="{name}"><color rgba="{colours[name]}"/></material>'


def _visual(shape: str, xyz, rpy=(0, 0, 0), material="module", name=None) -> str:
    name_attribute = f' name="{name}"' if name else ""
    return (
        f'<visual{name_attribute}><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
        f"<geometry>{shape}</geometry>{_material(material)}</visual>"
    )


def _links(params: DHParameters) -> list[_Link]:
    links = []
    for i in range(NUM_JOINTS):
        edge, mass, length = MODULE_EDGE[i], LINK_MASS[i], params.d[i]
        visuals = [_visual(f'<box size="{_fmt((edge, edge, edge))}"/>', (0, 0, 0))]
        if length > 0.0:
            # Tube from the module to the next joint along the DH z axis.
            tube = length - edge / 2
            visuals.append(
                _visual(
                    f'<cylinder radius="{TUBE_RADIUS}" length="{_num(tube)}"/>',
                    (0, 0, edge / 2 + tube / 2), material="tube",
                )
            )
            center = (0.0, 0.0, length / 2)
            inertia = _box_inertia(mass, 2 * TUBE_RADIUS, 2 * TUBE_RADIUS, length)
        else:
            center = (0.0, 0.0, 0.0)
            inertia = _box_inertia(mass, edge, edge, edge)
        links.append(_Link(f"link_{i + 1}", mass, center, inertia, tuple(visuals)))
    return links


def amtec_r7_urdf(params: DHParameters = AMTEC_R7, p_EL=None) -> str:
    """The URDF text of the arm with base link ``base``, links ``link_1..link_7`` and the
    end-effector link ``ee`` (DH frame 7) carrying the four diodes at ``p_EL`` (4x3 [m];
    default: the tetrahedron of :func:`optiguide.cell.tetrahedron_diodes`)."""
    p_EL = tetrahedron_diodes() if p_EL is None else np.asarray(p_EL, dtype=float)
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by scripts/generate_models.py from optiguide.kinematics.AMTEC_R7;",
        "     do not edit: regenerate. Masses, inertias and module limits are estimates",
        "     (see the optiguide.model_files docstring). -->",
        '<robot name="amtec_r7">',
        '  <link name="base">',
        '    <inertial><mass value="10"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>',
        "    " + _visual('<cylinder radius="0.09" length="0.04"/>', (0, 0, 0.02), material="flange"),
        "  </link>",
    ]
    X_fixed = np.eye(4)  # fixed part of the previous DH row
    parent = "base"
    for i, link in enumerate(_links(params)):
        lines.append(f'  <link name="{link.name}">')
        lines.append(
            f'    <inertial><origin xyz="{_fmt(link.center_of_mass)}"/><mass value="{link.mass:g}"/>'
            f'<inertia ixx="{link.inertia[0]:.6g}" ixy="0" ixz="0" iyy="{link.inertia[1]:.6g}" '
            f'iyz="0" izz="{link.inertia[2]:.6g}"/></inertial>'
        )
        lines.extend("    " + visual for visual in link.visuals)
        lines.append("  </link>")
        X_origin = X_fixed @ _rot_z(params.theta_offset[i])
        limit = params.joint_limit[i]
        lines.append(
            f'  <joint name="joint_{i + 1}" type="revolute">'
            f'<parent link="{parent}"/><child link="{link.name}"/>{_origin(X_origin)}'
            f'<axis xyz="0 0 {params.joint_sign[i]:g}"/>'
            f'<limit lower="{_num(-limit)}" upper="{_num(limit)}" effort="{MAX_TORQUE[i]:g}" '
            f'velocity="{MAX_VELOCITY[i]:g}"/></joint>'
        )
        lines.append(
            f'  <transmission name="transmission_{i + 1}"><type>transmission_interface/SimpleTransmission</type>'
            f'<joint name="joint_{i + 1}"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>'
            f'<actuator name="actuator_{i + 1}"><mechanicalReduction>1</mechanicalReduction></actuator>'
            "</transmission>"
        )
        X_fixed = _fixed_part(params.d[i], params.a[i], params.alpha[i])
        parent = link.name
    diodes = [
        "    " + _visual(f'<sphere radius="{DIODE_RADIUS}"/>', p, material="diode") for p in p_EL
    ]
    lines += [
        '  <link name="ee">',
        '    <inertial><mass value="0.2"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>',
        "    " + _visual('<cylinder radius="0.045" length="0.012"/>', (0, 0, -0.006), material="flange"),
        # The diode holder: a post from the flange to the apex diode.
        "    " + _visual(
            f'<cylinder radius="0.004" length="{_num(p_EL[:, 2].max())}"/>',
            (0, 0, p_EL[:, 2].max() / 2), material="flange",
        ),
        *diodes,
        "  </link>",
        f'  <joint name="ee_fixed" type="fixed"><parent link="{parent}"/><child link="ee"/>{_origin(X_fixed)}</joint>',
        "</robot>",
        "",
    ]
    return "\n".join(lines)


# The slide: travel [m] of the rail around its origin, and the carriage it carries.
SLIDE_TRAVEL = (-0.40, 0.40)
CARRIAGE_MASS = 8.0
# Effort limit of the slide drive [N] (a stepper on a toothed belt; estimate).
SLIDE_FORCE = 400.0


def slide_urdf(X_OK) -> str:
    """The URDF text of the slide: ``slide_base`` (the rail; its frame is the object
    frame O at slide position 0), the prismatic joint ``slide`` along x, and the
    ``carriage`` (frame O) with the strut and the two cameras at ``X_OK`` (4x4 each;
    their visuals are named ``camera_<k>_body`` and ``camera_<k>_lens``)."""
    lower, upper = SLIDE_TRAVEL
    rail_length = upper - lower
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by scripts/generate_models.py from optiguide.cell (Table 6.2);",
        "     do not edit: regenerate. Masses are estimates. -->",
        '<robot name="slide">',
        '  <link name="slide_base">',
        '    <inertial><mass value="20"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>',
        "    " + _visual(
            f'<box size="{_num(rail_length)} 0.08 0.04"/>', ((upper + lower) / 2, 0, -0.10), material="rail"
        ),
        "  </link>",
        '  <link name="carriage">',
        f'    <inertial><origin xyz="0 0 -0.05"/><mass value="{CARRIAGE_MASS:g}"/>'
        '<inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/></inertial>',
        "    " + _visual('<box size="0.16 0.20 0.04"/>', (0, 0, -0.06), material="carriage"),
    ]
    for k, X_OK_k in enumerate(X_OK, start=1):
        p, rpy = X_OK_k[:3, 3], _rpy_of(X_OK_k[:3, :3])
        # Strut from the carriage up to the camera, then the camera body and its lens
        # (the optical axis is the camera's z axis).
        strut = p[2] + 0.04
        lines.append(
            "    " + _visual(f'<box size="0.02 0.02 {_num(strut)}"/>', (p[0], p[1], p[2] - strut / 2 - 0.02),
                             material="carriage")
        )
        camera_body = np.array([0.0, 0.0, -0.02, 1.0])
        lines.append(
            "    " + _visual('<box size="0.05 0.05 0.04"/>', (X_OK_k @ camera_body)[:3], rpy,
                             material="camera", name=f"camera_{k}_body")
        )
        lens = np.array([0.0, 0.0, 0.008, 1.0])
        lines.append(
            "    " + _visual('<cylinder radius="0.012" length="0.016"/>', (X_OK_k @ lens)[:3], rpy,
                             material="lens", name=f"camera_{k}_lens")
        )
    lines += [
        "  </link>",
        '  <joint name="slide" type="prismatic"><parent link="slide_base"/><child link="carriage"/>'
        '<origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>'
        f'<limit lower="{lower:g}" upper="{upper:g}" effort="{SLIDE_FORCE:g}" velocity="0.5"/></joint>',
        '  <transmission name="slide_transmission"><type>transmission_interface/SimpleTransmission</type>'
        '<joint name="slide"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>'
        '<actuator name="slide_drive"><mechanicalReduction>1</mechanicalReduction></actuator>'
        "</transmission>",
        "</robot>",
        "",
    ]
    return "\n".join(lines)


def model_file_texts() -> dict[str, str]:
    """File name -> text of every generated model in ``models/``: the arm with the true
    DH parameters, and the slide with the cameras of Table 6.2 (the slide's frame is the
    object frame; its placement in the world is the station's business)."""
    return {
        "amtec_r7.urdf": amtec_r7_urdf(AMTEC_R7),
        "slide.urdf": slide_urdf(camera_poses_in_object()),
    }
