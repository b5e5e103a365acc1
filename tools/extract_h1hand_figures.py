"""Write the compact figures file ``figures.json`` that :mod:`envs.h1hand.robot` and :mod:`envs.h1hand.scenes`
build the suite from.

The inputs are HumanoidBench's published figures: ``h1hand_figures.json`` (the robot, read from its compiled
model) and ``humanoidbench_tasks.json`` (the robot's collision model and the 14 task scenes). Only numbers are
carried over (names, tree, inertias, joint and actuator parameters, contact parameters, the bounding boxes of
the mesh collision hulls, scene dimensions); the collision primitives are fitted by our own code in
:mod:`envs.h1hand.collision`. Run once::

    python -m tools.extract_h1hand_figures ../shared/reference/h1hand_figures.json \\
        ../shared/reference/humanoidbench_tasks.json
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

OUT = Path(__file__).resolve().parents[1] / "envs" / "h1hand" / "figures.json"

_KEEP = {
    "bodies": ("name", "parent", "pos", "quat", "mass", "inertia_pos", "inertia_quat", "diag_inertia"),
    "joints": ("name", "body", "type", "axis", "range", "damping", "armature", "frictionloss", "qpos_index"),
    "actuators": ("name", "transmission", "target", "kp", "kv", "ctrlrange", "forcerange"),
    "tendons": ("name", "joints", "coefs"),
    "sites": ("name", "body", "pos"),
    "sensors": ("name", "type", "object"),
    "collision_geoms": ("body", "type", "pos", "quat", "size", "aabb_half_extent"),
}
_EXACT = {"bodies": ("mass", "inertia_pos", "inertia_quat", "diag_inertia")}  # not rounded, see compact()
_CONTACT_FIELDS = ("solref", "solimp", "friction", "condim")
_IDENTITY = [1.0, 0.0, 0.0, 0.0]


def _round(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, 7) + 0.0  # also turns -0.0 into 0.0
    if isinstance(value, list):
        return [_round(v) for v in value]
    return value


def _exact(value: Any) -> Any:
    if isinstance(value, float):
        return value + 0.0  # only -0.0 becomes 0.0
    if isinstance(value, list):
        return [_exact(v) for v in value]
    return value


def compact(figures: dict[str, Any]) -> dict[str, Any]:
    """Keep the robot figures the builder needs, in a stable field order.

    Every number is rounded to 1e-7 except the body inertials (:data:`_EXACT`), which are carried at the full
    precision the figures give: the hands' smallest principal inertias are ~1.6e-7 kg m^2, which 1e-7 steps
    would move by up to 25 %.
    """
    out: dict[str, Any] = {key: figures[key] for key in ("option", "sizes", "geom_defaults")}
    for section, fields in _KEEP.items():
        exact = _EXACT.get(section, ())
        out[section] = [{f: (_exact if f in exact else _round)(item[f]) for f in fields} for item in figures[section]]
    out["contact_excludes"] = figures["contact_excludes"]
    out["keyframe_qpos0"] = _round(figures["keyframe_qpos0"])
    return out


# --- the collision model ----------------------------------------------------------------------------------------
def _numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", text)]


def compact_collision(robot_model: dict[str, Any]) -> dict[str, Any]:
    """Contact parameters per geom group, the mesh hulls' bounding boxes, the foot sole and the site sizes."""
    params = robot_model["contact_parameters"]
    sole = _numbers(robot_model["foot_hull"]["sole"])  # "flat face at z = -0.07 ..., x a..b, y c..d"
    hulls = [
        {
            "body": g["body"],
            "geom_pos": _round(g["geom_pos"]),
            "geom_quat": _round(g["geom_quat"]),
            "center": _round(g["aabb_center_geom_frame"]),
            "half": _round(g["aabb_half_geom_frame"]),
            "body_min": _round(g["body_frame_min"]),
            "body_max": _round(g["body_frame_max"]),
        }
        for g in robot_model["mesh_collision_geoms"]
    ]
    return {
        "groups": {group: {f: _round(params[group][f]) for f in _CONTACT_FIELDS} for group in ("body", "hand")},
        "self_collision_pairs": robot_model["self_collision"]["allowed_geom_pairs"],
        "mesh_hulls": hulls,
        "foot_sole": {
            "z": _round(sole[0]),
            "x": _round(sole[1:3]),
            "y": _round(sole[3:5]),
            "top": _round(robot_model["foot_hull"]["body_frame_max"][2]),
        },
        "site_sizes": {
            name: _round(site["size"]) for name, site in robot_model["sites"].items() if isinstance(site, dict)
        },  # the list also holds a scalar note
    }


# --- the scenes ---------------------------------------------------------------------------------------------------
def _geom(
    name: str, kind: str, size: list[float], pos: list[float], quat: list[float] | None = None, visual: bool = False
) -> dict[str, Any]:
    return {
        "name": name,
        "type": kind,
        "size": _round(size),
        "pos": _round(pos),
        "quat": _round(quat or _IDENTITY),
        "visual": visual,
    }


def _body(
    name: str,
    pos: list[float],
    geoms: list[dict[str, Any]],
    joint: str | None = None,
    inertial: dict[str, Any] | None = None,
) -> dict[str, Any]:
    return {"name": name, "pos": _round(pos), "joint": joint, "inertial": inertial, "geoms": geoms}


def _local(pos: list[float], origin: list[float]) -> list[float]:
    return [p - o for p, o in zip(pos, origin, strict=True)]


def _boxes(objects: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The listed boxes (walls, barriers) as world geoms named by their reference label."""
    return [_geom(o["name"], "box", o["half_size"], o["pos"], o["quat"]) for o in objects if "pos" in o]


def _expand(pos: Any) -> list[list[float]]:
    """``"(+-0.19, +-0.19, 0.225)"`` -> the four sign combinations; a plain list stays one position."""
    if not isinstance(pos, str):
        return [pos]
    parts = [p.strip() for p in pos.strip("()").split(",")]
    out: list[list[float]] = [[]]
    for part in parts:
        values = [float(part[2:]), -float(part[2:])] if part.startswith("+-") else [float(part)]
        out = [prefix + [v] for prefix in out for v in values]
    return out


def _hurdle(scene: dict[str, Any]) -> dict[str, Any]:
    barriers, hurdles = scene["objects"][:3], scene["objects"][3]
    bodies = [_body(b["name"].removesuffix("_collision"), [0.0, 0.0, 0.0], _boxes([b])) for b in barriers]
    world = [
        _geom(f"hurdle_{k}", "box", hurdles["half_size"], [x, 0.0, hurdles["half_size"][2]])
        for k, x in enumerate(hurdles["x"], start=1)
    ]
    return {"world": world, "bodies": bodies}


def _crawl(scene: dict[str, Any]) -> dict[str, Any]:
    origin = [2.2, 0.0, 0.0]  # body "tunnel" (x_range starts there)
    assert scene["derived"]["x_range"][0] == origin[0]
    geoms = [_geom(o["name"], "box", o["half_size"], _local(o["pos"], origin), o["quat"]) for o in scene["objects"]]
    return {"world": [], "bodies": [_body("tunnel", origin, geoms)]}


def _maze(scene: dict[str, Any]) -> dict[str, Any]:
    blocks = scene["objects"][0]
    origin = _numbers(blocks["rule"].split("at (", 1)[1])[:2] + [0.0]  # "body 'maze' at (-2.25, -2.25, 0)"
    geoms = [_geom(b["name"], "box", blocks["half_size"], _local(b["pos"], origin)) for b in blocks["blocks"]]
    return {"world": [], "bodies": [_body("maze", origin, geoms)], "grid": blocks["grid_rows_north_to_south"]}


def _chair(scene: dict[str, Any], free: bool) -> dict[str, Any]:
    chair = scene["objects"][0]
    geoms = [
        _geom(f"chair_{box['role'].split()[0]}_collision", "box", box["half_size"], box["local_pos"])
        for box in chair["collision_boxes"]
    ]
    for box in chair["visual_boxes"]:
        role = box["role"].split(" x")[0].replace(" ", "_")
        for i, pos in enumerate(_expand(box["local_pos"])):
            geoms.append(_geom(f"chair_{role}_{i}_visual", "box", box["half_size"], pos, visual=True))
    inertial = {
        "mass": _round(chair["mass"]),
        "diag_inertia": _round(chair["inertia_diag"]),
        "ipos": _round(chair["ipos"]),
        "iquat": _round(chair["iquat"]),
    }
    body = _body(chair["body"], chair["body_pos"], geoms, chair["joint"] if free else None, inertial)
    return {"world": [], "bodies": [body]}


def _balance(scene: dict[str, Any]) -> dict[str, Any]:
    bodies = []
    for obj in scene["objects"]:
        size = obj["half_size"] if obj["type"] == "box" else [obj["radius"], 0.0, 0.0]
        inertial = {
            "mass": _round(obj["mass"]),
            "diag_inertia": _round(obj["inertia_diag"]),
            "ipos": [0.0, 0.0, 0.0],
            "iquat": _IDENTITY,
        }
        joint = obj["joint"] if obj["free"] else None
        bodies.append(
            _body(obj["name"], obj["pos"], [_geom(obj["geom"], obj["type"], size, [0.0, 0.0, 0.0])], joint, inertial)
        )
    return {"world": [], "bodies": bodies}


def _stair(scene: dict[str, Any]) -> dict[str, Any]:
    steps = scene["objects"][3]["boxes"]
    geoms = [_geom(f"stair_{k // 5}_{k % 5}", "box", b["half_size"], b["pos"]) for k, b in enumerate(steps)]
    return {"world": _boxes(scene["objects"][:3]), "bodies": [_body("stairs", [0.0, 0.0, 0.0], geoms)]}


def _slide(scene: dict[str, Any]) -> dict[str, Any]:
    prism = scene["objects"][3]
    return {
        "world": _boxes(scene["objects"][:3]),
        "bodies": [],
        "prism": {"vertices": _round(prism["mesh_vertices_local"]), "offsets_x": _round(prism["offsets_x"])},
    }


def _pole(scene: dict[str, Any]) -> dict[str, Any]:
    barriers, poles = scene["objects"][:3], scene["objects"][3]
    bodies = [_body(b["body"], [0.0, 0.0, 0.0], _boxes([b])) for b in barriers]
    rows: dict[int, list[dict[str, Any]]] = {}
    for pole in poles["poles"]:
        rows.setdefault(int(pole["name"].split("_")[1][1:]), []).append(pole)
    size = [poles["radius"], poles["half_height"], 0.0]
    for i, row in sorted(rows.items()):
        origin = [float(i), 0.0, 0.0]
        geoms = [_geom(p["name"], "cylinder", size, _local(p["pos"], origin)) for p in row]
        bodies.append(_body(f"pole_row_{i}", origin, geoms))
    return {"world": [], "bodies": bodies}


_SCENES = {
    "hurdle": _hurdle,
    "crawl": _crawl,
    "maze": _maze,
    "sit_simple": lambda s: _chair(s, free=False),
    "sit_hard": lambda s: _chair(s, free=True),
    "balance_simple": _balance,
    "balance_hard": _balance,
    "stair": _stair,
    "slide": _slide,
    "pole": _pole,
}


def compact_scenes(tasks: dict[str, Any]) -> dict[str, Any]:
    """Per task: the robot's keyframe root, the props (world geoms and bodies) and the objects' keyframe."""
    out = {}
    for task, info in tasks.items():
        scene = _SCENES[task](info["scene"]) if task in _SCENES else {"world": [], "bodies": []}
        scene["robot_root"] = _round(info["reset"]["keyframe_root"])
        objects_qpos0 = info["reset"].get("keyframe_objects", [])
        if task == "sit_hard":
            objects_qpos0 = info["scene"]["objects"][0]["keyframe_qpos"]
        scene["objects_qpos0"] = [_round(float(v)) for v in objects_qpos0]
        out[task] = scene
    return out


def compact_all(robot: dict[str, Any], tasks: dict[str, Any]) -> dict[str, Any]:
    """The whole figures file: robot, collision model and scenes."""
    out = compact(robot)
    out["collision"] = compact_collision(tasks["robot_model"])
    out["scenes"] = compact_scenes(tasks["tasks"])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot", type=Path, help="path to h1hand_figures.json")
    parser.add_argument("tasks", type=Path, help="path to humanoidbench_tasks.json")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    data = compact_all(json.loads(args.robot.read_text()), json.loads(args.tasks.read_text()))
    lines = ",\n".join(f"{json.dumps(k)}: {json.dumps(v, separators=(',', ':'))}" for k, v in data.items())
    args.out.write_text("{\n" + lines + "\n}\n")
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
