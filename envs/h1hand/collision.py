"""The robot's collision model: upstream's convex hulls, or primitives fitted to them.

Upstream collides 28 of its 90 robot collision geoms as meshes: the pelvis, torso, hip roll / pitch, knee, ankle,
shoulder pitch / roll / yaw and elbow links and the ten distal finger and thumb links. MuJoCo collides a mesh
geom through the convex hull of its vertices, so each of them is built here as a mesh of its hull's vertices
(``collision_hulls.npz``, written by :mod:`tools.extract_h1hand_hulls` from HumanoidBench's published hull
figures), placed by the geom pose the figures give in the same compiled frame. MuJoCo recentres the new mesh on
its own centroid and moves the geom frame to match, so the hull sits where upstream's does in its body, and
collides as upstream's (``collision="hull"``, the default).

``collision="primitive"`` (not the default; its physics is faster, see BENCHMARKS.md) is the earlier model, in which
each hull becomes one primitive fitted to the hull's bounding box as the figures give it (in the geom frame,
which MuJoCo aligns with the mesh's principal axes, and in the body frame):

- the feet: a box whose underside is the hull's flat sole (0.29 x 0.027 m at z = -0.07 in the ankle frame),
  reaching up to the top of the hull, so standing, stepping and the foot-floor penetration are as upstream;
- the pelvis: its hull box;
- every other hull (thighs, shins, hip rolls, torso, arm links, finger and thumb tips): a capsule along the
  longest axis of the geom-frame box, spanning the box's length, radius the mean of its two shorter
  half-extents, or the smaller one where the cross-section is flat (the torso, 0.18 x 0.34 m), so that the
  capsule does not stand out in front of and behind the hull. The legs' hulls (hip roll, thigh, shin) sit
  tilted in their geom-frame boxes, so such a capsule would stand 1-5 cm out of the body-frame box, into the
  hip and the chair; their capsules are the largest that also lie in the body-frame box (thinner or shorter, and moved).

Measured against upstream's hulls (volume overlap, intersection over union), this rule gives 0.6-0.84 per link;
a contact near a shape's boundary can then exist in one model only (see the README's parity section).
In both models the 62 primitive collision geoms (hip-yaw cylinders, the hands' boxes, capsules, cylinders and
spheres) are kept as upstream has them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

HULLS_PATH = Path(__file__).with_name("collision_hulls.npz")
COLLISION_MODELS = ("hull", "primitive")
HAND_PREFIXES = ("lh_", "rh_")
FOOT_BODIES = ("left_ankle_link", "right_ankle_link")
BOX_HULL_BODIES = ("pelvis",)
BODY_BOX_BODIES = tuple(
    f"{side}_{link}" for side in ("left", "right") for link in ("hip_roll_link", "hip_pitch_link", "knee_link")
)
FLAT_RATIO = 0.6  # cross-sections flatter than this (shorter / longer half-extent) are fitted by the smaller


@dataclass(frozen=True)
class Primitive:
    """A collision primitive in its body's frame (MuJoCo type name, size, position, orientation)."""

    type: str
    size: tuple[float, float, float]
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Hull:
    """A mesh collision geom as upstream's convex hull: the mesh's name and vertices (in the compiled mesh frame,
    float32 as MuJoCo stores them) and the geom's pose in its body in that frame."""

    mesh: str
    vertices: np.ndarray
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]


@lru_cache(maxsize=1)
def hulls() -> dict[str, Hull]:
    """The 28 hulls of ``collision_hulls.npz``, keyed by body (read once)."""
    with np.load(HULLS_PATH) as arrays:
        rows = zip(arrays["geom_body"], arrays["geom_mesh"], arrays["geom_pos"], arrays["geom_quat"], strict=True)
        return {
            str(body): Hull(str(mesh), arrays[f"vertices/{mesh}"], _vec(pos), _quat(quat))
            for body, mesh, pos, quat in rows
        }


def _quat_to_mat(quat: Any) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def _mat_to_quat(mat: np.ndarray) -> tuple[float, float, float, float]:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(mat).reshape(-1))
    return _quat(quat)


def _quat(values: Any) -> tuple[float, float, float, float]:
    w, x, y, z = (float(v) for v in values)  # exactly four: a short quaternion is an error
    return w, x, y, z


def _vec(values: Any) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def hull_box(hull: dict[str, Any]) -> Primitive:
    """The hull's bounding box in the body frame."""
    low, high = np.asarray(hull["body_min"]), np.asarray(hull["body_max"])
    return Primitive("box", _vec((high - low) / 2), _vec((high + low) / 2))


def hull_capsule(hull: dict[str, Any]) -> Primitive:
    """A capsule along the longest axis of the hull's geom-frame box, as long as the box, radius the mean of
    the two shorter half-extents (the smaller one for a flat cross-section)."""
    rot = _quat_to_mat(hull["geom_quat"])
    center = np.asarray(hull["geom_pos"]) + rot @ np.asarray(hull["center"])
    half = np.asarray(hull["half"], dtype=float)
    axis = int(np.argmax(half))
    section = np.delete(half, axis)
    flat = section.min() < FLAT_RATIO * section.max()
    radius = float(section.min() if flat else section.mean())
    half_length = max(float(half[axis]) - radius, 0.0)
    # Reorder the geom frame's axes so that z (MuJoCo's capsule axis) is the box's longest axis.
    frame = rot[:, [(axis + 1) % 3, (axis + 2) % 3, axis]]
    return Primitive("capsule", (radius, half_length, 0.0), _vec(center), _mat_to_quat(frame))


def fit_into_box(capsule: Primitive, low: np.ndarray, high: np.ndarray) -> Primitive:
    """The largest capsule (by volume) with ``capsule``'s axis, radius and length at most ``capsule``'s, that
    lies in the box ``low``-``high`` (moved as little as needed)."""
    radius0, half_length0 = capsule.size[0], capsule.size[1]
    axis = np.abs(_quat_to_mat(capsule.quat)[:, 2])
    half = (np.asarray(high) - np.asarray(low)) / 2
    best = (0.0, 0.0, 0.0)  # (volume, radius, half-length)
    for radius in np.linspace(radius0, 0.0, 201)[:-1]:
        room = (half - radius) / np.maximum(axis, 1e-12)  # half-length that fits along each box axis
        if np.any(half < radius):
            continue
        half_length = min(half_length0, float(room.min()))
        volume = np.pi * radius**2 * (2 * half_length + 4 * radius / 3)
        if volume > best[0]:
            best = (volume, float(radius), half_length)
    _, radius, half_length = best
    reach = axis * half_length + radius  # the capsule's half-extent along each box axis
    center = np.clip(capsule.pos, np.asarray(low) + reach, np.asarray(high) - reach)
    return Primitive("capsule", (radius, half_length, 0.0), _vec(center), capsule.quat)


def foot_box(sole: dict[str, Any]) -> Primitive:
    """A box whose underside is the foot's sole, up to the top of the foot's hull."""
    (x0, x1), (y0, y1), bottom, top = sole["x"], sole["y"], sole["z"], sole["top"]
    size = ((x1 - x0) / 2, (y1 - y0) / 2, (top - bottom) / 2)
    return Primitive("box", _vec(size), _vec(((x1 + x0) / 2, (y1 + y0) / 2, (top + bottom) / 2)))


def collision_primitive(geom: dict[str, Any], hulls: dict[str, dict[str, Any]], sole: dict[str, Any]) -> Primitive:
    """The primitive of one collision geom of the figures (``hulls``: the mesh hulls keyed by body)."""
    if geom["type"] != "mesh":
        return Primitive(geom["type"], _vec(geom["size"]), _vec(geom["pos"]), tuple(geom["quat"]))
    body = geom["body"]
    if body in FOOT_BODIES:
        return foot_box(sole)
    if body not in hulls:
        raise ValueError(f"No hull figures for the mesh collision geom of body {body!r}.")
    hull = hulls[body]
    if body in BOX_HULL_BODIES:
        return hull_box(hull)
    capsule = hull_capsule(hull)
    if body in BODY_BOX_BODIES:
        capsule = fit_into_box(capsule, np.asarray(hull["body_min"]), np.asarray(hull["body_max"]))
    return capsule


def is_hand(body: str) -> bool:
    """Whether ``body`` belongs to one of the two dexterous hands (their own contact parameters)."""
    return body.startswith(HAND_PREFIXES)
