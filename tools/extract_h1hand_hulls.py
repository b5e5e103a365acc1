"""Write ``collision_hulls.npz``, the convex hulls of the robot's 28 mesh collision geoms, from HumanoidBench's
published hull figures (``h1hand_collision_hulls.json``).

MuJoCo collides a mesh geom through the convex hull of its vertices, so a mesh made of a hull's vertices
collides as the original mesh does. The figures give, per geom (pelvis, torso, hip roll / pitch, knee, ankle,
shoulder pitch / roll / yaw, elbow, the ten distal finger and thumb links), the hull's vertices in the compiled
mesh frame and the geom's pose in its body in that same frame; :mod:`envs.h1hand.robot` builds the meshes
from this file (see :mod:`envs.h1hand.collision`). Only numbers are carried over: the vertices (float32, as
MuJoCo stores them, so exactly the figures' values), one array per distinct mesh (the four fingers of a hand
share one), and each geom's body, mesh and pose. The contact parameters are checked against the body and hand
groups of ``figures.json``, which the builder uses. Run once::

    python -m tools.extract_h1hand_hulls ../shared/reference/h1hand_collision_hulls.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "envs" / "h1hand" / "collision_hulls.npz"
FIGURES = OUT.with_name("figures.json")
_CONTACT_FIELDS = ("friction", "condim", "solref", "solimp")


def _check_contacts(hulls: dict[str, Any], figures: dict[str, Any]) -> None:
    """Every hull's contact parameters are those of its group in ``figures.json`` (hand or body)."""
    groups = figures["collision"]["groups"]
    for key, hull in hulls.items():
        group = groups["hand" if hull["body"].startswith(("lh_", "rh_")) else "body"]
        for field in _CONTACT_FIELDS:
            if not np.allclose(hull[field], group[field]):
                raise ValueError(f"{key}: {field} {hull[field]} differs from figures.json's {group[field]}.")
        if (hull["contype"], hull["conaffinity"]) != (1, 1):
            raise ValueError(f"{key}: contype / conaffinity {hull['contype']} / {hull['conaffinity']}, expected 1 / 1.")


def compact(hulls: dict[str, Any], figures: dict[str, Any]) -> dict[str, np.ndarray]:
    """The arrays of ``collision_hulls.npz``: ``geom_body``, ``geom_mesh`` (names, in the figures' geom order),
    ``geom_pos`` (28, 3), ``geom_quat`` (28, 4), and ``vertices/<mesh>`` (float32, (n, 3)) per distinct mesh."""
    order = [geom["body"] for geom in figures["collision_geoms"] if geom["type"] == "mesh"]
    by_body = {hull["body"]: hull for hull in hulls.values()}
    if sorted(by_body) != sorted(order):
        raise ValueError(f"Hull bodies {sorted(by_body)} differ from the mesh geoms of figures.json {sorted(order)}.")
    _check_contacts(hulls, figures)
    out: dict[str, np.ndarray] = {
        "geom_body": np.array(order),
        "geom_mesh": np.array([by_body[body]["mesh"] for body in order]),
        "geom_pos": np.array([by_body[body]["geom_pos"] for body in order], dtype=np.float64),
        "geom_quat": np.array([by_body[body]["geom_quat"] for body in order], dtype=np.float64),
    }
    for body in order:
        hull = by_body[body]
        vertices = np.asarray(hull["hull_vertices"], dtype=np.float64)
        as_float32 = vertices.astype(np.float32)
        if not np.array_equal(as_float32.astype(np.float64), vertices):
            raise ValueError(f"{body}: hull vertices are not float32 values.")
        key = f"vertices/{hull['mesh']}"
        if key in out and not np.array_equal(out[key], as_float32):
            raise ValueError(f"Mesh {hull['mesh']!r} has different hulls on different bodies.")
        out[key] = as_float32
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("hulls", type=Path, help="h1hand_collision_hulls.json")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    arrays = compact(json.loads(args.hulls.read_text()), json.loads(FIGURES.read_text()))
    np.savez_compressed(args.out, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as allow_pickle
    meshes = [key for key in arrays if key.startswith("vertices/")]
    total = sum(arrays[key].shape[0] for key in meshes)
    print(f"wrote {args.out}: {arrays['geom_body'].size} geoms, {len(meshes)} meshes, {total} vertices")


if __name__ == "__main__":
    main()
