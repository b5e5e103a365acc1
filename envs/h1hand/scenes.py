"""The 14 locomotion scenes: a floor, the robot of :mod:`envs.h1hand.robot` and each task's props.

Every prop is built from HumanoidBench's scene figures (``figures.json``, section ``scenes``): hurdles and
barriers, the tunnel, the maze blocks, the chair (static in sit_simple, free in sit_hard, with its mass and
inertia), the balance board and sphere, the stair pyramids and walls, the slide ramps and walls, the pole grid
and barriers. The geoms that the reward and termination rules read keep upstream's names
(``left_barrier_collision``, ``block_collision_<r><c>``, ``pole_r<i>_c<j>``, ``stand_board_collision``,
``pivot_sphere_collision``, body ``chair``). The robot comes first, so its 76 ``qpos`` / 75 ``qvel`` entries
come first; free objects follow in upstream's order (board before sphere).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import mujoco
import numpy as np

from envs.h1hand.robot import add_robot, figures, set_options, tighten_mesh_bounds

_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
}
_PROP_RGBA = (0.62, 0.42, 0.3, 1.0)
_FREE_RGBA = (0.35, 0.5, 0.7, 1.0)
_VISUAL_GROUP, _HIDDEN_GROUP = 2, 3  # groups 0-2 are drawn by default


def scene_figures(task: str) -> dict[str, Any]:
    """The scene figures of ``task``: robot keyframe root, world geoms, bodies, objects' keyframe qpos."""
    scenes = figures()["scenes"]
    if task not in scenes:
        raise ValueError(f"Unknown h1hand task {task!r}; choose one of {sorted(scenes)}.")
    return scenes[task]


def _add_geom(body: mujoco.MjsBody, info: dict[str, Any], drawn: bool, rgba: tuple[float, ...]) -> None:
    """One prop geom: collision geoms collide with everything, visual copies with nothing."""
    visual = info["visual"]
    body.add_geom(
        name=info["name"],
        type=_GEOM_TYPES[info["type"]],
        size=info["size"],
        pos=info["pos"],
        quat=info["quat"],
        contype=0 if visual else 1,
        conaffinity=0 if visual else 1,
        group=_VISUAL_GROUP if visual else (0 if drawn else _HIDDEN_GROUP),
        rgba=list(rgba),
    )


def _add_body(spec: mujoco.MjSpec, info: dict[str, Any]) -> None:
    body = spec.worldbody.add_body(name=info["name"], pos=info["pos"])
    if info["joint"] is not None:
        body.add_freejoint(name=info["joint"])
    if info["inertial"] is not None:
        inertial = info["inertial"]
        body.explicitinertial = True
        body.mass, body.inertia = inertial["mass"], inertial["diag_inertia"]
        body.ipos, body.iquat = inertial["ipos"], inertial["iquat"]
    has_visuals = any(geom["visual"] for geom in info["geoms"])
    rgba = _FREE_RGBA if info["joint"] is not None else _PROP_RGBA
    for geom in info["geoms"]:
        _add_geom(body, geom, drawn=not has_visuals, rgba=rgba)


def _add_slide_ramps(spec: mujoco.MjSpec, prism: dict[str, Any]) -> None:
    """Upstream's slide is 9 copies of a convex prism mesh (a ramp up to a ridge and down again). Here each
    ramp is a box whose top face is the ramp's surface and whose end faces are normal to it; the two boxes of a
    prism are exactly the prism above the floor (they reach below it, where nothing can go)."""
    vertices = np.asarray(prism["vertices"], dtype=float)
    x0, ridge_x, x1 = sorted({float(v[0]) for v in vertices})
    height = float(vertices[:, 2].max())
    half_width = float(np.abs(vertices[:, 1]).max())
    body = spec.worldbody.add_body(name="slides")
    for k, offset in enumerate(prism["offsets_x"]):
        for name, start, end in (("up", (x0, 0.0), (ridge_x, height)), ("down", (ridge_x, height), (x1, 0.0))):
            (sx, sz), (ex, ez) = start, end
            slope = np.arctan2(ez - sz, ex - sx)
            length = float(np.hypot(ex - sx, ez - sz))
            half_thickness = height / np.cos(slope) / 2  # reaches the floor below the ridge
            normal = np.array([-np.sin(slope), np.cos(slope)])
            center = (np.array([sx + ex, sz + ez]) / 2) - half_thickness * normal
            body.add_geom(
                name=f"slide_{k}_{name}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[length / 2, half_width, half_thickness],
                pos=[offset + center[0], 0.0, center[1]],
                quat=[np.cos(-slope / 2), 0.0, np.sin(-slope / 2), 0.0],
                rgba=list(_PROP_RGBA),
            )


def _add_goal_marker(spec: mujoco.MjSpec) -> None:
    """Reach's goal is task state; this mocap sphere only draws it (no collision, no degrees of freedom)."""
    marker = spec.worldbody.add_body(name="goal_marker", mocap=True)
    marker.add_geom(
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.05, 0, 0],
        rgba=[0.9, 0.2, 0.2, 0.6],
        contype=0,
        conaffinity=0,
        group=_VISUAL_GROUP,
    )


def _base_spec(collision: str = "hull") -> mujoco.MjSpec:
    """Options, sky, light, checker floor and the robot (with the ``collision`` model of :func:`add_robot`)."""
    spec = mujoco.MjSpec()
    set_options(spec)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.55, 0.7, 0.9],
        rgb2=[0.1, 0.15, 0.25],
        width=256,
        height=256,
    )
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.3, 0.33, 0.36],
        rgb2=[0.22, 0.24, 0.27],
        width=512,
        height=512,
    )
    material = spec.add_material(name="grid", texrepeat=[1, 1], reflectance=0.05)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    material.texuniform = True
    spec.worldbody.add_light(
        name="sun",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0, 0, 5],
        dir=[-0.3, 0.2, -1],
        diffuse=[0.8, 0.8, 0.8],
        castshadow=False,
    )
    # A plane collides everywhere; its size only sets how far it is drawn.
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[100, 100, 0.1], material="grid")
    add_robot(spec, collision)
    return spec


def build_spec(task: str, collision: str = "hull") -> mujoco.MjSpec:
    """The uncompiled scene of ``task`` with the robot in it (``collision``: ``"hull"`` or ``"primitive"``, see
    :mod:`envs.h1hand.collision`)."""
    scene = scene_figures(task)
    spec = _base_spec(collision)
    for geom in scene["world"]:
        _add_geom(spec.worldbody, geom, drawn=True, rgba=_PROP_RGBA)
    for body in scene["bodies"]:
        _add_body(spec, body)
    if "prism" in scene:
        _add_slide_ramps(spec, scene["prism"])
    if task == "reach":
        _add_goal_marker(spec)
    return spec


@cache
def build_model(task: str, collision: str = "hull") -> mujoco.MjModel:
    """The compiled scene of ``task`` (cached; environments share it and never modify it)."""
    model = build_spec(task, collision).compile()
    tighten_mesh_bounds(model)
    return model


def keyframe_qpos(task: str) -> np.ndarray:
    """The task's keyframe ``qpos``: the robot's posture with the task's root pose, then the free objects'."""
    scene = scene_figures(task)
    robot = np.asarray(figures()["keyframe_qpos0"], dtype=float)
    robot[:7] = scene["robot_root"]
    return np.concatenate([robot, np.asarray(scene["objects_qpos0"], dtype=float)])
