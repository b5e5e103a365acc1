"""The 14 locomotion scenes: a floor plus each task's props, around the robot of :mod:`envs.h1hand.robot`.

The layouts (hurdle heights, stair rise, slopes, pole grid, maze walls, chair, balance board) are our own
re-creation of HumanoidBench's scenes, not copies of its assets. The robot is always added first, so its
76 ``qpos`` / 75 ``qvel`` entries come first; free objects (chair, board, sphere) follow.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Callable

import mujoco
import numpy as np

from envs.h1hand.robot import SCENE_CONAFFINITY, SCENE_CONTYPE, add_robot, set_options

_BOX = mujoco.mjtGeom.mjGEOM_BOX
_WALL_RGBA = (0.62, 0.42, 0.3, 1.0)
_PROP_RGBA = (0.35, 0.5, 0.7, 1.0)

# Heights of the standing surface above the floor (balance boards raise the robot).
BALANCE_BOARD_TOP = 0.37
SPHERE_RADIUS = 0.15
BOARD_HALF = (0.4, 0.4, 0.035)
CHAIR_SEAT_TOP = 0.5
CHAIR_POS = (-0.4, 0.0)
MAZE_CHECKPOINTS = ((3.0, 0.0), (3.0, 6.0), (6.0, 6.0))
REACH_TARGET_LOW, REACH_TARGET_HIGH = (0.2, -0.2, 0.8), (0.6, 0.6, 1.6)


def _static_box(spec: mujoco.MjSpec, name: str, center: tuple[float, ...], half: tuple[float, ...],
                rgba: tuple[float, ...] = _WALL_RGBA, quat: tuple[float, ...] = (1, 0, 0, 0)) -> None:
    spec.worldbody.add_geom(
        name=name, type=_BOX, pos=list(center), size=list(half), quat=list(quat), rgba=list(rgba),
        contype=SCENE_CONTYPE, conaffinity=SCENE_CONAFFINITY,
    )


def _base_spec() -> mujoco.MjSpec:
    """Options, sky, light, checker floor and the robot."""
    spec = mujoco.MjSpec()
    set_options(spec)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.55, 0.7, 0.9], rgb2=[0.1, 0.15, 0.25], width=256, height=256)
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.3, 0.33, 0.36], rgb2=[0.22, 0.24, 0.27], width=512, height=512)
    material = spec.add_material(name="grid", texrepeat=[1, 1], reflectance=0.05)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    material.texuniform = True
    spec.worldbody.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0, 0, 5],
                             dir=[-0.3, 0.2, -1], diffuse=[0.8, 0.8, 0.8], castshadow=False)
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[60, 60, 0.1], material="grid",
                            contype=SCENE_CONTYPE, conaffinity=SCENE_CONAFFINITY)
    add_robot(spec)
    return spec


def _flat(spec: mujoco.MjSpec) -> None:
    """Stand, walk, run: the floor only."""


def _reach(spec: mujoco.MjSpec) -> None:
    """A visual target the left hand reaches for (moved on reset through a mocap body)."""
    target = spec.worldbody.add_body(name="target", mocap=True, pos=[0.4, 0.2, 1.2])
    target.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0], rgba=[0.9, 0.2, 0.2, 0.6],
                    contype=0, conaffinity=0)


def _hurdle(spec: mujoco.MjSpec) -> None:
    """Thin 4 m wide hurdles every 4 m along the track, 0.15 to 0.35 m high."""
    heights = (0.15, 0.25, 0.35)
    for i, x in enumerate(np.arange(3.0, 60.0, 4.0)):
        h = heights[i % len(heights)]
        _static_box(spec, f"hurdle_{i}", (float(x), 0.0, h / 2), (0.05, 2.0, h / 2))


def _crawl(spec: mujoco.MjSpec) -> None:
    """A 2 m wide tunnel with its ceiling 1.25 m above the floor, starting 1 m ahead of the robot."""
    _static_box(spec, "tunnel_roof", (16.0, 0.0, 1.25 + 0.05), (15.0, 1.1, 0.05))
    for side in (-1, 1):
        _static_box(spec, f"tunnel_wall_{side}", (16.0, 1.05 * side, 0.65), (15.0, 0.05, 0.65), _PROP_RGBA)


def _maze(spec: mujoco.MjSpec) -> None:
    """A 2 m wide corridor through the checkpoints (0,0) -> (3,0) -> (3,6) -> (6,6), walls 1.5 m high."""
    walls = (  # (x0, y0, x1, y1) centre lines
        (-1, -1, 4, -1), (-1, -1, -1, 1), (-1, 1, 2, 1), (4, -1, 4, 5),
        (2, 1, 2, 7), (2, 7, 7, 7), (4, 5, 7, 5), (7, 5, 7, 7),
    )
    for i, (x0, y0, x1, y1) in enumerate(walls):
        half = (abs(x1 - x0) / 2 + 0.05, abs(y1 - y0) / 2 + 0.05, 0.75)
        _static_box(spec, f"maze_wall_{i}", ((x0 + x1) / 2, (y0 + y1) / 2, 0.75), half)
    for i, (x, y) in enumerate(MAZE_CHECKPOINTS):
        spec.worldbody.add_site(name=f"checkpoint_{i}", pos=[x, y, 0.01], size=[0.3, 0.005, 0],
                                type=mujoco.mjtGeom.mjGEOM_CYLINDER, rgba=[0.2, 0.8, 0.3, 0.5])


def _chair(parent: mujoco.MjsBody, offset: tuple[float, float, float]) -> None:
    """Seat (0.5 x 0.5 m, top at 0.5 m), four legs and a back rest, as geoms of ``parent``."""
    ox, oy, oz = offset
    seat_half = (0.25, 0.25, 0.03)
    common = dict(type=_BOX, contype=SCENE_CONTYPE, conaffinity=SCENE_CONAFFINITY, rgba=list(_PROP_RGBA))
    parent.add_geom(name="chair_seat", pos=[ox, oy, oz + CHAIR_SEAT_TOP - seat_half[2]], size=list(seat_half), **common)
    leg_h = (CHAIR_SEAT_TOP - 2 * seat_half[2]) / 2
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        parent.add_geom(name=f"chair_leg_{i}", pos=[ox + 0.22 * sx, oy + 0.22 * sy, oz + leg_h],
                        size=[0.025, 0.025, leg_h], **common)
    parent.add_geom(name="chair_back", pos=[ox - 0.23, oy, oz + CHAIR_SEAT_TOP + 0.3], size=[0.02, 0.25, 0.3], **common)


def _sit_simple(spec: mujoco.MjSpec) -> None:
    """A fixed chair right behind the robot."""
    _chair(spec.worldbody, (CHAIR_POS[0], CHAIR_POS[1], 0.0))


def _sit_hard(spec: mujoco.MjSpec) -> None:
    """The chair as a free 6 kg body; its pose is randomised on reset."""
    chair = spec.worldbody.add_body(name="chair", pos=[CHAIR_POS[0], CHAIR_POS[1], 0.0])
    chair.add_freejoint(name="chair_free")
    chair.explicitinertial = True
    chair.mass, chair.ipos, chair.inertia = 6.0, [0.0, 0.0, 0.45], [0.3, 0.3, 0.25]
    _chair(chair, (0.0, 0.0, 0.0))


def _board(spec: mujoco.MjSpec) -> None:
    board = spec.worldbody.add_body(name="board", pos=[0.0, 0.0, BALANCE_BOARD_TOP - BOARD_HALF[2]])
    board.add_freejoint(name="board_free")
    board.explicitinertial = True
    board.mass, board.inertia = 4.0, [0.215, 0.215, 0.427]
    board.add_geom(name="board", type=_BOX, size=list(BOARD_HALF), rgba=list(_PROP_RGBA),
                   contype=SCENE_CONTYPE, conaffinity=SCENE_CONAFFINITY)


def _balance_simple(spec: mujoco.MjSpec) -> None:
    """A free board on a fixed sphere (sphere top 0.30 m, board top 0.37 m)."""
    spec.worldbody.add_geom(name="sphere", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[SPHERE_RADIUS, 0, 0],
                            pos=[0, 0, SPHERE_RADIUS], rgba=list(_WALL_RGBA),
                            contype=SCENE_CONTYPE, conaffinity=SCENE_CONAFFINITY)
    _board(spec)


def _balance_hard(spec: mujoco.MjSpec) -> None:
    """A free board on a free 3 kg sphere that rolls on the floor (it is pushed on reset)."""
    sphere = spec.worldbody.add_body(name="sphere_body", pos=[0, 0, SPHERE_RADIUS])
    sphere.add_freejoint(name="sphere_free")
    sphere.add_geom(name="sphere", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[SPHERE_RADIUS, 0, 0], mass=3.0,
                    rgba=list(_WALL_RGBA), contype=SCENE_CONTYPE, conaffinity=SCENE_CONAFFINITY)
    sphere.explicitinertial = True
    sphere.mass, sphere.inertia = 3.0, [0.4 * 3.0 * SPHERE_RADIUS**2] * 3
    _board(spec)


def _stair(spec: mujoco.MjSpec) -> None:
    """Ten 0.1 m steps up (0.4 m deep), a 2 m landing, ten steps down; repeated twice, 4 m wide."""
    rise, run, n = 0.1, 0.4, 10
    x = 1.5
    for flight in range(2):
        for i in range(n):
            h = rise * (i + 1)
            _static_box(spec, f"stair_up_{flight}_{i}", (x + run / 2, 0.0, h / 2), (run / 2, 2.0, h / 2))
            x += run
        _static_box(spec, f"stair_top_{flight}", (x + 1.0, 0.0, rise * n / 2), (1.0, 2.0, rise * n / 2))
        x += 2.0
        for i in range(n):
            h = rise * (n - i)
            _static_box(spec, f"stair_down_{flight}_{i}", (x + run / 2, 0.0, h / 2), (run / 2, 2.0, h / 2))
            x += run
        x += 2.0


def _slide(spec: mujoco.MjSpec) -> None:
    """Ramps of 10 degrees: 5 m up, a 2 m plateau, 5 m down; repeated twice, 4 m wide."""
    slope = np.deg2rad(10.0)
    length, thick = 5.0, 0.1
    top = length * np.sin(slope)
    x = 1.5
    for k in range(2):
        for sign, name in ((1, "up"), (-1, "down")):
            run = length * np.cos(slope)
            cx, cz = x + run / 2, top / 2 - thick / 2 * np.cos(slope)
            quat = (np.cos(-sign * slope / 2), 0.0, np.sin(-sign * slope / 2), 0.0)
            _static_box(spec, f"slide_{name}_{k}", (cx, 0.0, cz), (length / 2, 2.0, thick / 2), quat=quat)
            x += run
            if sign == 1:
                _static_box(spec, f"slide_top_{k}", (x + 1.0, 0.0, top / 2), (1.0, 2.0, top / 2))
                x += 2.0
        x += 2.0


def _pole(spec: mujoco.MjSpec) -> None:
    """A grid of 2 m poles (3 cm radius), 1 m apart, leaving the robot's start free."""
    for i, x in enumerate(np.arange(1.0, 21.0, 1.0)):
        for j, y in enumerate((-2.5, -1.5, -0.5, 0.5, 1.5, 2.5)):
            spec.worldbody.add_geom(name=f"pole_{i}_{j}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.03, 1.0, 0],
                                    pos=[float(x) + 0.5 * (j % 2), y, 1.0], rgba=list(_WALL_RGBA),
                                    contype=SCENE_CONTYPE, conaffinity=SCENE_CONAFFINITY)


SCENES: dict[str, Callable[[mujoco.MjSpec], None]] = {
    "stand": _flat, "walk": _flat, "run": _flat, "reach": _reach, "hurdle": _hurdle, "crawl": _crawl,
    "maze": _maze, "sit_simple": _sit_simple, "sit_hard": _sit_hard, "balance_simple": _balance_simple,
    "balance_hard": _balance_hard, "stair": _stair, "slide": _slide, "pole": _pole,
}


def build_spec(task: str) -> mujoco.MjSpec:
    """The uncompiled scene of ``task`` with the robot in it."""
    spec = _base_spec()
    SCENES[task](spec)
    return spec


@lru_cache(maxsize=None)
def build_model(task: str) -> mujoco.MjModel:
    """The compiled scene of ``task`` (cached; environments share it and never modify it)."""
    return build_spec(task).compile()
