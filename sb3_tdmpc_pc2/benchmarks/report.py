"""The report of the benchmark: its section of BENCHMARKS.md, and its figures as strict JSON.

:func:`markdown_section` renders the results of :func:`~sb3_tdmpc_pc2.benchmarks.benchmark.run` as tables
(:func:`cpu_small_rows` those of the cpu_small rows), :func:`write_markdown` puts them between
:data:`MARK_START` and :data:`MARK_END` in a file (adding the section where it has none), and ``_json_safe``
writes non-finite floats as ``None`` for the JSON line that ends the output.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from sb3_tdmpc_pc2.benchmarks.benches import CPU_SMALL_LEARN_ENVS
from sb3_tdmpc_pc2.benchmarks.synthetic import BUFFER_LIMIT_BYTES, _dims

MARK_START, MARK_END = "<!-- benchmark:start -->", "<!-- benchmark:end -->"
SECTION_TITLE = "## Planner and update (python -m sb3_tdmpc_pc2.benchmarks.benchmark)"


def markdown_section(results: dict[str, Any], command: str) -> str:
    """The generated part of the BENCHMARKS.md section (between the markers)."""
    configs = results["configs"].values()
    n_envs = sorted({int(k.rsplit("_n", 1)[1]) for c in configs for k in c if k.startswith("plan_ms_n")})
    head = [
        "config",
        *[f"plan n={n} ms/call (ms/action)" for n in n_envs],
        *[f"plan n={n} ratio (best run; layer shapes)" for n in n_envs],
        "update ms",
        "update ratio (best run; layer shapes)",
        "plan GFLOP (n=1)",
        "update GFLOP",
        f"CPU share (plan {', '.join(f'n={n}' for n in n_envs)}; update)",
    ]
    rows = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for key, c in results["configs"].items():
        cells = [f"`{key}`"]
        cells += [
            f"{c[f'plan_ms_n{n}']:.0f} ({c[f'plan_ms_per_action_n{n}']:.0f})" if f"plan_ms_n{n}" in c else "–"
            for n in n_envs
        ]
        cells += [
            f"{c[f'plan_ratio_n{n}']:.2f}× ({c[f'plan_ratio_best_n{n}']:.2f}×; {c[f'plan_layer_ratio_n{n}']:.2f}×)"
            if f"plan_ms_n{n}" in c
            else "–"
            for n in n_envs
        ]
        cells += [
            f"{c['update_ms']:.0f}",
            f"{c['update_ratio']:.2f}× ({c['update_ratio_best']:.2f}×; {c['update_layer_ratio']:.2f}×)",
        ]
        shares = ", ".join(f"{c[f'plan_cpu_share_n{n}']:.2f}" if f"plan_ms_n{n}" in c else "–" for n in n_envs)
        cells += [f"{c['plan_gflop']:.1f}", f"{c['update_gflop']:.1f}", f"{shares}; {c['update_cpu_share']:.2f}"]
        rows.append("| " + " | ".join(cells) + " |")
    load = results["load_average"]
    lines = [
        "Command:",
        "",
        "```bash",
        command,
        "```",
        "",
        f"Machine: {results['machine']}; device `{results['device']}`, torch {results['torch']}, "
        f"{results['threads']} threads; load average {load[0]:.2f} before, {load[3]:.2f} after; "
        f"medians of {results['repeats']} runs. Dense fp32 matmul throughput "
        f"{results['matmul_gflops']:.0f} GFLOP/s at the start (median of all probes "
        f"{results['matmul_gflops_run_median']:.0f} GFLOP/s).",
        "",
        *rows,
        "",
    ]
    if results["learn"]:
        lines += [
            "| `learn` (cartpole-swingup) | env steps/s | plan + update ms per step (isolated, above) "
            "| 1 / (plan + update) | fraction | time in plan + update |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for key, e in results["learn"].items():
            isolated = e.get("isolated_plan_update_ms")
            isolated_text = "" if isolated is None else f" ({isolated:.0f})"
            lines.append(
                f"| `{key}` | {e['steps_per_s']:.2f} | {e['plan_ms'] + e['update_ms']:.0f}{isolated_text} | "
                f"{e['plan_update_bound']:.2f} | {e['fraction_of_bound']:.2f} | {e['plan_update_share']:.2f} |"
            )
        lines.append("")
    small = results.get("cpu_small") or {}
    if small:
        lines += cpu_small_rows(small)
    for key, t in results["compile_seconds"].items():
        lines.append(
            f"- compile time `{key}` (first plan; first update): cold cache {t['cold_plan_s']:.0f} s; "
            f"{t['cold_update_s']:.0f} s, warm cache {t['warm_plan_s']:.0f} s; {t['warm_update_s']:.0f} s"
        )
    memory = results.get("learn_memory") or {}
    if memory:
        lines.append(
            f"- peak RSS of `learn` with a full buffer (`{memory['config']}`: size, dims, steps): "
            f"{memory['peak_rss_mb']:.0f} MB, of which the buffer {memory['buffer_gb']:.3f} GB "
            f"({memory['buffer_bytes_per_step']:.0f} bytes per step)"
        )
    for dims, nbytes in results["buffer_bytes_per_step"].items():
        within = "within" if nbytes * 1e6 <= BUFFER_LIMIT_BYTES else "over"
        lines.append(
            f"- replay buffer {dims}: {nbytes:.0f} bytes per stored step, {nbytes * 1e6 / 1e9:.3f} GB per 1M "
            f"steps ({within} the paper's 1.4 GB)"
        )
    lines.append(f"- peak RSS of the benchmark process: {results['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)


def cpu_small_rows(small: dict[str, dict[str, float]]) -> list[str]:
    """The markdown table of the cpu_small rows (ours, the reference, the speed-up; learn steps/s)."""
    lines = [
        "| cpu_small, 1 thread | plan ms | update ms | reference plan ms | reference update ms "
        "| speed-up of plan + update |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for dims, e in small.items():
        for mode in (m for m in ("compiled", "eager") if f"plan_ms_{m}" in e):
            reference = (
                [f"{e['reference_plan_ms']:.1f}", f"{e['reference_update_ms']:.1f}", f"{e[f'speedup_{mode}']:.1f}×"]
                if "reference_plan_ms" in e
                else ["–", "–", "–"]
            )
            lines.append(
                f"| `{dims}` {mode} | {e[f'plan_ms_{mode}']:.2f} | {e[f'update_ms_{mode}']:.2f} | "
                + " | ".join(reference)
                + " |"
            )
    lines += [
        "",
        "| cpu_small `learn`, 1 thread, compiled | env steps/s | plan + update ms per step | 1 / (plan + update) "
        "| fraction | time in plan + update |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for dims, e in small.items():
        if "learn_steps_per_s" in e:
            env = CPU_SMALL_LEARN_ENVS.get(_dims(dims), dims)
            lines.append(
                f"| `{env}` | {e['learn_steps_per_s']:.0f} | {e['learn_plan_ms'] + e['learn_update_ms']:.2f} | "
                f"{e['learn_plan_update_bound']:.0f} | {e['learn_fraction_of_bound']:.2f} | "
                f"{e['learn_plan_update_share']:.2f} |"
            )
    return [*lines, ""]


def write_markdown(path: str, results: dict[str, Any], command: str) -> None:
    """Replace the text between the markers in ``path``; add the section (first) when it has none."""
    body = f"{MARK_START}\n{markdown_section(results, command)}\n{MARK_END}"
    text = open(path).read() if os.path.exists(path) else "# Benchmarks\n"
    if MARK_START in text and MARK_END in text:
        before, rest = text.split(MARK_START, 1)
        text = before + body + rest.split(MARK_END, 1)[1]
    else:
        section = f"{SECTION_TITLE}\n\n{body}\n\n"
        index = text.find("\n## ")
        text = text.rstrip("\n") + "\n\n" + section if index < 0 else text[: index + 1] + section + text[index + 1 :]
    with open(path, "w") as f:
        f.write(text)


def _json_safe(value: Any) -> Any:
    """``value`` with non-finite floats as ``None`` (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
