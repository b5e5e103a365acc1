"""``python -m envs.dmc [--markdown]``: list the DMControl IDs with their observation/action sizes."""

from __future__ import annotations

import argparse

from envs.dmc import env_dims, env_ids
from envs.dmc.tasks import TASKS


def markdown_table() -> str:
    """A Markdown table of every DMControl ID, its dm-control task and its obs/action sizes."""
    rows = ["| ID | dm-control task | obs dim | action dim |", "|---|---|---:|---:|"]
    for env_id in env_ids():
        obs_dim, act_dim = env_dims(env_id)
        domain, task = TASKS[env_id]
        rows.append(f"| `{env_id}` | `{domain}/{task}` | {obs_dim} | {act_dim} |")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table with obs/action sizes")
    args = parser.parse_args()
    if args.markdown:
        print(markdown_table())
    else:
        print("\n".join(env_ids()))


if __name__ == "__main__":
    main()
