"""The H1-hand robot, built in code with :class:`mujoco.MjSpec` from HumanoidBench's figures.

Every body, joint, actuator, tendon, site and sensor is taken from ``figures.json`` (see
:mod:`tools.extract_h1hand_figures`) in the upstream order, so ``qpos`` has 76 entries and ``qvel`` 75.
The collision model is upstream's: the 90 collision geoms (62 primitives and 28 meshes made of upstream's convex
hulls, see :mod:`envs.h1hand.collision`) all have contype = conaffinity = 1, so any two of them collide unless they
are on the same body, on a parent-child pair (MuJoCo's parent filter) or on one of the 4 excluded body pairs: 3722
self-collision candidate pairs, and every scene geom. The hands use their own solref/solimp. ``collision="primitive"``
builds the earlier primitives fitted to the hulls instead.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from envs.h1hand.collision import COLLISION_MODELS, collision_primitive, hulls, is_hand

FIGURES_PATH = Path(__file__).with_name("figures.json")
ROBOT_NQ, ROBOT_NV = 76, 75  # the robot's qpos / qvel entries, first in every scene

# Position of the tracking camera relative to the robot's centre of mass (it looks at the centre of mass).
TRACK_CAMERA_OFFSET = (-1.2, -3.2, 1.8)
COLLISION_GROUP = 0  # drawn: no visual meshes ship, the collision geoms are what a render shows

_PRIMITIVES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}
_SITE_RADIUS = 0.01
_ROBOT_RGBA = (0.55, 0.58, 0.64, 1.0)
_HAND_RGBA = (0.25, 0.26, 0.3, 1.0)


@lru_cache(maxsize=1)
def figures() -> dict[str, Any]:
    """The suite's figures (parsed once)."""
    return json.loads(FIGURES_PATH.read_text())


def _add_body(parent: mujoco.MjsBody, info: dict[str, Any]) -> mujoco.MjsBody:
    body = parent.add_body(name=info["name"], pos=info["pos"], quat=info["quat"])
    body.explicitinertial = True
    body.mass = info["mass"]
    body.ipos = info["inertia_pos"]
    body.iquat = info["inertia_quat"]
    # The figures give the inertials at full precision, and every principal inertia is positive (the smallest,
    # the thumb bases', 1.6e-7 kg m^2), so they are used as given: no floor. A zero or degenerate one (failing
    # the triangle inequality) would not compile: MuJoCo's compiler refuses it, which is the guard.
    body.inertia = info["diag_inertia"]
    return body


def _add_joint(body: mujoco.MjsBody, info: dict[str, Any]) -> None:
    if info["type"] == "free":
        body.add_freejoint(name=info["name"])
        return
    body.add_joint(
        name=info["name"],
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=info["axis"],
        range=info["range"],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        damping=info["damping"],
        armature=info["armature"],
        frictionloss=info["frictionloss"],
    )


def _add_collision_geoms(spec: mujoco.MjSpec, bodies: dict[str, mujoco.MjsBody], collision: str) -> None:
    fig = figures()
    groups = fig["collision"]["groups"]
    mesh_hulls = {hull["body"]: hull for hull in fig["collision"]["mesh_hulls"]}
    convex = hulls() if collision == "hull" else {}
    for geom in fig["collision_geoms"]:
        hand = is_hand(geom["body"])
        params = groups["hand" if hand else "body"]
        contact = {
            "contype": 1,
            "conaffinity": 1,
            "condim": params["condim"],
            "friction": params["friction"],
            "solref": params["solref"],
            "solimp": params["solimp"],
            "group": COLLISION_GROUP,
            "rgba": _HAND_RGBA if hand else _ROBOT_RGBA,
        }
        if geom["type"] == "mesh" and collision == "hull":
            hull = convex[geom["body"]]
            if spec.mesh(hull.mesh) is None:  # the four fingers of a hand share one mesh
                spec.add_mesh(name=hull.mesh, uservert=hull.vertices.astype(np.float64).ravel().tolist())
            bodies[geom["body"]].add_geom(
                type=mujoco.mjtGeom.mjGEOM_MESH, meshname=hull.mesh, pos=list(hull.pos), quat=list(hull.quat), **contact
            )
            continue
        primitive = collision_primitive(geom, mesh_hulls, fig["collision"]["foot_sole"])
        bodies[geom["body"]].add_geom(
            type=_PRIMITIVES[primitive.type],
            size=list(primitive.size),
            pos=list(primitive.pos),
            quat=list(primitive.quat),
            **contact,
        )


def add_robot(spec: mujoco.MjSpec, collision: str = "hull") -> None:
    """Add the H1-hand robot (bodies, joints, geoms, sites, tendons, actuators, sensors) to ``spec``.

    ``collision``: ``"hull"`` (upstream's convex hulls, the default) or ``"primitive"`` (primitives fitted to
    them, see :mod:`envs.h1hand.collision`).
    """
    if collision not in COLLISION_MODELS:
        raise ValueError(f"Unknown collision model {collision!r}; choose one of {COLLISION_MODELS}.")
    fig = figures()
    spec.compiler.degree = False  # the figures are in radians
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    bodies: dict[str, mujoco.MjsBody] = {"world": spec.worldbody}
    for info in fig["bodies"]:
        bodies[info["name"]] = _add_body(bodies[info["parent"]], info)
    for info in sorted(fig["joints"], key=lambda j: j["qpos_index"]):
        _add_joint(bodies[info["body"]], info)
    _add_collision_geoms(spec, bodies, collision)
    site_sizes = fig["collision"]["site_sizes"]
    for info in fig["sites"]:
        radius = site_sizes.get(info["name"], _SITE_RADIUS)
        site = bodies[info["body"]].add_site(name=info["name"], pos=info["pos"], size=[radius, radius, radius])
        site.group = 4
    for info in fig["tendons"]:
        tendon = spec.add_tendon(name=info["name"])
        for joint, coef in zip(info["joints"], info["coefs"], strict=True):
            tendon.wrap_joint(joint, coef)
    for info in fig["actuators"]:
        kp, kv = info["kp"], abs(info["kv"])
        spec.add_actuator(
            name=info["name"],
            target=info["target"],
            trntype=mujoco.mjtTrn.mjTRN_JOINT if info["transmission"] == "joint" else mujoco.mjtTrn.mjTRN_TENDON,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED,
            gainprm=[kp] + [0.0] * 9,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE,
            biasprm=[0.0, -kp, -kv] + [0.0] * 7,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            ctrlrange=info["ctrlrange"],
            forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            forcerange=info["forcerange"],
        )
    for a, b in fig["contact_excludes"]:
        spec.add_exclude(bodyname1=a, bodyname2=b)
    sensor_objects = {
        "mjSENS_TOUCH": mujoco.mjtObj.mjOBJ_SITE,
        "mjSENS_VELOCIMETER": mujoco.mjtObj.mjOBJ_SITE,
        "mjSENS_SUBTREELINVEL": mujoco.mjtObj.mjOBJ_BODY,
    }
    for info in fig["sensors"]:
        spec.add_sensor(
            name=info["name"],
            type=getattr(mujoco.mjtSensor, info["type"]),
            objtype=sensor_objects[info["type"]],
            objname=info["object"],
        )
    # Tracking camera: keeps its offset to the robot's centre of mass, looking at it from the side and above.
    offset = np.array(TRACK_CAMERA_OFFSET)
    forward = -offset / np.linalg.norm(offset)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    bodies["pelvis"].add_camera(
        name="track",
        mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM,
        pos=offset.tolist(),
        xyaxes=[*right, *np.cross(right, forward)],
    )


def tighten_mesh_bounds(model: mujoco.MjModel) -> None:
    """Bound each mesh geom by its farthest hull vertex instead of MuJoCo's sphere through its box's corners.

    The collision driver skips a geom pair whose centres lie farther apart than the sum of their bounding radii;
    MuJoCo compiles a mesh's radius as that of the sphere through the corners of its bounding box, 4-34 % larger
    than the hull's own. The hull's farthest vertex still bounds every point of it, so the same contacts are
    found (bit for bit), and fewer pairs reach the narrow phase.
    """
    for geom in np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
        mesh = model.geom_dataid[geom]
        start = model.mesh_vertadr[mesh]
        vertices = model.mesh_vert[start : start + model.mesh_vertnum[mesh]].astype(np.float64)
        model.geom_rbound[geom] = min(model.geom_rbound[geom], np.linalg.norm(vertices, axis=1).max() * (1 + 1e-9))


def set_options(spec: mujoco.MjSpec) -> None:
    """Simulation options of the figures: timestep 0.002, Newton, 100 / 50 iterations, eulerdamp on."""
    opt = figures()["option"]
    spec.option.timestep = opt["timestep"]
    spec.option.iterations = opt["iterations"]
    spec.option.ls_iterations = opt["ls_iterations"]
    spec.option.solver = getattr(mujoco.mjtSolver, f"mjSOL_{opt['solver'].upper()}")
    if not opt["eulerdamp"]:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP


def keyframe_qpos() -> np.ndarray:
    """The keyframe posture ``qpos0`` (76 entries): root at 0.98 m, knees bent, everything else zero."""
    return np.asarray(figures()["keyframe_qpos0"], dtype=np.float64)
