"""Write the compact figures file ``figures.json`` that :mod:`envs.h1hand.robot` builds the robot from.

The input is HumanoidBench's published robot figures (``h1hand_figures.json``, read from its compiled
model). Only numbers are carried over (names, tree, inertias, joint and actuator parameters); the
collision geometry is re-fitted by our own code in :mod:`envs.h1hand.robot`. Run once::

    python -m envs.h1hand.extract_figures ../shared/reference/h1hand_figures.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

OUT = Path(__file__).with_name("figures.json")

_KEEP = {
    "bodies": ("name", "parent", "pos", "quat", "mass", "inertia_pos", "inertia_quat", "diag_inertia"),
    "joints": ("name", "body", "type", "axis", "range", "damping", "armature", "frictionloss", "qpos_index"),
    "actuators": ("name", "transmission", "target", "kp", "kv", "ctrlrange", "forcerange"),
    "tendons": ("name", "joints", "coefs"),
    "sites": ("name", "body", "pos"),
    "sensors": ("name", "type", "object"),
    "collision_geoms": ("body", "type", "pos", "quat", "size", "aabb_half_extent"),
}


def _round(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, 7) + 0.0  # also turns -0.0 into 0.0
    if isinstance(value, list):
        return [_round(v) for v in value]
    return value


def compact(figures: dict[str, Any]) -> dict[str, Any]:
    """Keep the figures the robot builder needs, in a stable field order."""
    out: dict[str, Any] = {key: figures[key] for key in ("option", "sizes", "geom_defaults")}
    for section, fields in _KEEP.items():
        out[section] = [{f: _round(item[f]) for f in fields} for item in figures[section]]
    out["contact_excludes"] = figures["contact_excludes"]
    out["keyframe_qpos0"] = _round(figures["keyframe_qpos0"])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="path to h1hand_figures.json")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    data = compact(json.loads(args.source.read_text()))
    lines = ",\n".join(f"{json.dumps(k)}: {json.dumps(v, separators=(',', ':'))}" for k, v in data.items())
    args.out.write_text("{\n" + lines + "\n}\n")
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
