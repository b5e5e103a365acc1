"""The H1-hand robot, built in code with :class:`mujoco.MjSpec` from HumanoidBench's figures.

Every body, joint, actuator, tendon, site and sensor is taken from ``figures.json`` (see
:mod:`envs.h1hand.extract_figures`) in the upstream order, so ``qpos`` has 76 entries and ``qvel`` 75.
HumanoidBench's meshes cannot ship; each mesh collision geom is replaced by a primitive fitted to the
mesh's listed half-extents (our own fitting rule, :func:`fit_primitive`), the feet by flat boxes.
Robot geoms collide with the scene; within the robot only the two legs collide (a speed choice).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

FIGURES_PATH = Path(__file__).with_name("figures.json")

# Collision filtering: robot geoms touch scene geoms (floor, props, free objects), which touch everything;
# within the robot only the left leg touches the right leg (the feet and shins cannot pass through each
# other). A pair collides when (contype1 & conaffinity2) or (contype2 & conaffinity1).
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
SCENE_CONTYPE, SCENE_CONAFFINITY = 1, 3
LEFT_LEG_BIT, RIGHT_LEG_BIT = 4, 8

# Feet: a flat box per ankle link, in the ankle body's frame. Length and fore-aft offset follow the foot
# mesh's extent; the sole sits at the height the keyframe posture puts on the ground (ankle 0.069 m up).
FOOT_CENTER = (0.039, 0.0, -0.045)
FOOT_HALF = (0.125, 0.04, 0.023)

# Position of the tracking camera relative to the robot's centre of mass (it looks at the centre of mass).
TRACK_CAMERA_OFFSET = (-1.2, -3.2, 1.8)

# Bodies whose mesh is fitted with a box (trunk pieces); every other mesh becomes a capsule.
_BOX_BODIES = ("pelvis", "torso_link")
_LEG_PREFIXES = tuple(f"{side}_{part}" for side in ("left", "right") for part in ("hip_pitch", "knee", "ankle"))
_PRIMITIVES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}
_MIN_RADIUS = 0.01
_ROBOT_RGBA = (0.55, 0.58, 0.64, 1.0)
_HAND_RGBA = (0.25, 0.26, 0.3, 1.0)


@lru_cache(maxsize=1)
def figures() -> dict[str, Any]:
    """The robot's figures (parsed once)."""
    return json.loads(FIGURES_PATH.read_text())


def _quat_to_mat(quat: Any) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def _mat_to_quat(mat: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def fit_primitive(geom: dict[str, Any]) -> tuple[str, list[float], list[float], list[float]]:
    """Fit a primitive to one collision geom of the figures: ``(type, size, pos, quat)``.

    Primitive geoms are kept as listed. A mesh becomes a box with the mesh's half-extents (trunk) or a
    capsule along the mesh's longest half-extent, with the mean of the two shorter ones as radius.
    """
    kind, pos, quat = geom["type"], list(geom["pos"]), list(geom["quat"])
    if kind != "mesh":
        return kind, list(geom["size"]), pos, quat
    half = np.asarray(geom["aabb_half_extent"], dtype=float)
    if geom["body"] in _BOX_BODIES:
        return "box", half.tolist(), pos, quat
    long_axis = int(np.argmax(half))
    radius = float(np.delete(half, long_axis).mean())
    half_length = max(float(half[long_axis]) - radius, 1e-3)
    # Rotate the geom frame so that its z axis (the capsule axis) is the mesh's longest axis.
    rot = _quat_to_mat(quat)
    perm = [(long_axis + 1) % 3, (long_axis + 2) % 3, long_axis]
    return "capsule", [radius, half_length, 0.0], pos, _mat_to_quat(rot[:, perm]).tolist()


def _add_body(parent: mujoco.MjsBody, info: dict[str, Any]) -> mujoco.MjsBody:
    body = parent.add_body(name=info["name"], pos=info["pos"], quat=info["quat"])
    body.explicitinertial = True
    body.mass = info["mass"]
    body.ipos = info["inertia_pos"]
    body.iquat = info["inertia_quat"]
    # The figures round inertias to 1e-6; the smallest finger links read 0. Floor them with a 1 cm solid
    # sphere of the listed mass (below the rounding step, so still consistent with the figures).
    floor = 0.4 * info["mass"] * _MIN_RADIUS**2
    body.inertia = [max(v, floor) for v in info["diag_inertia"]]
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


def _add_collision_geoms(bodies: dict[str, mujoco.MjsBody], geoms: list[dict[str, Any]], friction: list[float]) -> None:
    for geom in geoms:
        body = bodies[geom["body"]]
        if geom["body"].endswith("ankle_link"):
            kind, size, pos, quat = "box", list(FOOT_HALF), list(FOOT_CENTER), [1.0, 0.0, 0.0, 0.0]
        else:
            kind, size, pos, quat = fit_primitive(geom)
        hand = geom["body"].startswith(("lh_", "rh_"))
        contype, conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
        if geom["body"].startswith(_LEG_PREFIXES):
            left = geom["body"].startswith("left")
            contype |= LEFT_LEG_BIT if left else RIGHT_LEG_BIT
            conaffinity |= RIGHT_LEG_BIT if left else LEFT_LEG_BIT
        body.add_geom(
            type=_PRIMITIVES[kind],
            size=size,
            pos=pos,
            quat=quat,
            contype=contype,
            conaffinity=conaffinity,
            condim=3,
            friction=friction,
            rgba=_HAND_RGBA if hand else _ROBOT_RGBA,
        )


def add_robot(spec: mujoco.MjSpec) -> None:
    """Add the H1-hand robot (bodies, joints, geoms, sites, tendons, actuators, sensors) to ``spec``."""
    fig = figures()
    spec.compiler.degree = False  # the figures are in radians
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    bodies: dict[str, mujoco.MjsBody] = {"world": spec.worldbody}
    for info in fig["bodies"]:
        bodies[info["name"]] = _add_body(bodies[info["parent"]], info)
    for info in sorted(fig["joints"], key=lambda j: j["qpos_index"]):
        _add_joint(bodies[info["body"]], info)
    _add_collision_geoms(bodies, fig["collision_geoms"], fig["geom_defaults"]["friction"])
    for info in fig["sites"]:
        site = bodies[info["body"]].add_site(name=info["name"], pos=info["pos"], size=[0.01, 0.01, 0.01])
        if info["name"].endswith("_foot"):
            # Touch sensors integrate contacts inside the site volume: cover the sole.
            site.type = mujoco.mjtGeom.mjGEOM_BOX
            site.pos = [FOOT_CENTER[0], 0.0, FOOT_CENTER[2] - FOOT_HALF[2]]
            site.size = [FOOT_HALF[0], FOOT_HALF[1], 0.01]
        site.group = 4
    for info in fig["tendons"]:
        tendon = spec.add_tendon(name=info["name"])
        for joint, coef in zip(info["joints"], info["coefs"]):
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
