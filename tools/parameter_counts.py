"""Trainable parameter counts of the configurations the docs name, printed from the code so they cannot drift.

``python -m tools.parameter_counts [--markdown docs/parameter_counts.md]``

One convention throughout, TD-MPC2's (its size labels, "5M", count these): the parameters that receive
gradients — encoder, dynamics, reward, policy prior and the online Q ensemble. The target Q ensemble (a frozen
Polyak copy of the online one) is left out. The count depends on the task through the observation and action
sizes (the encoder's input, the dynamics', reward's and Q's action input, π's output).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

#: (configuration, its description, env, TDMPCPC2 keywords)
CONFIGURATIONS: tuple[tuple[str, str, str, dict[str, object]], ...] = (
    ("cpu-demo preset", "sizes 32/64/64, 2 Q heads", "Pendulum-v1", {"preset": "cpu-demo"}),
    ("cpu_small", "latent 32, hidden 64, encoder 64, 2 Q heads", "cartpole-swingup", {}),
    ("cpu_small", "latent 32, hidden 64, encoder 64, 2 Q heads", "cheetah-run", {}),
    ("cpu_small", "latent 32, hidden 64, encoder 64, 2 Q heads", "quadruped-walk", {}),
    ("cpu_small", "latent 32, hidden 64, encoder 64, 2 Q heads", "h1hand-walk", {}),
    ("cpu_small", "latent 32, hidden 64, encoder 64, 2 Q heads", "h1hand-run", {}),
    ("cpu_small *_medium", "latent 64, hidden 128, encoder 128, 5 Q heads", "cheetah-run", {"medium": True}),
    ("model_size=5 (the paper's)", "latent 512, hidden 512, encoder 256, 5 Q heads", "h1hand-run", {"size": 5}),
    ("model_size=5 (the paper's)", "latent 512, hidden 512, encoder 256, 5 Q heads", "cheetah-run", {"size": 5}),
)

SMALL = {"latent_dim": 32, "mlp_dim": 64, "enc_dim": 64, "num_q": 2}
MEDIUM = {"latent_dim": 64, "mlp_dim": 128, "enc_dim": 128, "num_q": 5}


def trainable_parameters(env: str, options: dict[str, object]) -> int:
    """The trainable parameters of a ``TDMPCPC2`` world model on ``env`` (the target Q ensemble left out)."""
    from sb3_tdmpc_pc2 import TDMPCPC2

    keywords: dict[str, object] = {"buffer_size": 1000, "learning_starts": 10, "discount": 0.99}
    if "preset" in options:
        keywords["preset"] = options["preset"]
    elif "size" in options:
        keywords["model_size"] = options["size"]
    else:
        keywords["policy_kwargs"] = dict(MEDIUM if options.get("medium") else SMALL)
    model = TDMPCPC2(env, **keywords)  # type: ignore[arg-type]
    return sum(p.numel() for p in model.policy.world_model.parameters() if p.requires_grad)


def _label(count: int) -> str:
    if count >= 1_000_000:
        return f"{count / 1e6:.2f}M"
    return f"{count / 1e3:.1f}k"


def table() -> str:
    """The Markdown table of every configuration's trainable parameters."""
    rows = [
        "| configuration | sizes | task | trainable parameters |",
        "|---|---|---|---|",
    ]
    for name, sizes, env, options in CONFIGURATIONS:
        count = trainable_parameters(env, options)
        rows.append(f"| {name} | {sizes} | `{env}` | {count:,} ({_label(count)}) |")
    return "\n".join(rows) + "\n"


HEADER = """# Parameter counts

Printed by `python -m tools.parameter_counts --markdown docs/parameter_counts.md` (a test checks that this
page is its output). Every count in these docs follows this convention: the **trainable** parameters, as
TD-MPC2's size labels count them — encoder, dynamics, reward, policy prior and the online Q ensemble, not the
target Q ensemble (a frozen copy of the online one). The task matters through its observation and action sizes.

"""


def main(argv: Sequence[str] | None = None) -> str:
    parser = argparse.ArgumentParser(prog="python -m tools.parameter_counts", description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", default=None, help="write the page (e.g. docs/parameter_counts.md)")
    args = parser.parse_args(argv)
    page = HEADER + table()
    if args.markdown:
        with open(args.markdown, "w") as file:
            file.write(page)
    print(page, end="")
    return page


if __name__ == "__main__":
    main()
