"""Performance tooling: latency and throughput benches, profiles, FLOP counts, the reference agent timed beside ours.

Not imported by the algorithm; ``python -m sb3_tdmpc_pc2.benchmarks`` (or ``tdmpcpc2-benchmark``) runs the bench.
"""
