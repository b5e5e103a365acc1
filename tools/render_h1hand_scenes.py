"""Render one PNG per H1-hand task of the robot standing in its scene (tracking camera)::

MUJOCO_GL=egl python -m tools.render_h1hand_scenes --out renders/
"""

from __future__ import annotations

import argparse
import os
import zlib
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless by default; must precede the mujoco import

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the IDs)
from envs.h1hand import TASK_NAMES


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an ``(H, W, 3)`` uint8 image as PNG (no imaging dependency)."""
    height, width, _ = image.shape
    raw = b"".join(b"\x00" + image[row].tobytes() for row in range(height))

    def chunk(kind: bytes, payload: bytes) -> bytes:
        body = kind + payload
        return len(payload).to_bytes(4, "big") + body + zlib.crc32(body).to_bytes(4, "big")

    header = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("renders"))
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES))
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        env = gym.make(f"h1hand-{task}", render_mode="rgb_array", width=args.width, height=args.height)
        env.reset(seed=0)
        path = args.out / f"h1hand-{task}.png"
        frame = env.render()
        assert isinstance(frame, np.ndarray)  # render_mode="rgb_array": one frame
        write_png(path, frame)
        env.close()
        print(path)


if __name__ == "__main__":
    main()
