# TD-M(PC)^2 with a larger world model than cpu_small's: each entry of tdmpcpc2.yml beside this file with latent 64,
# hidden 128, encoder 128 and 5 Q heads, the paper's count (cpu_small: 32 / 64 / 64 / 2; the paper's 5M model:
# 512 / 512 / 256 / 5). Batch and MPPI population stay at cpu_small's. RESULTS.md's cheetah-run test of whether
# capacity is what the small model lacks there:
# `python -m sb3_tdmpc_pc2.experiments.compare --algos tdmpcpc2_medium ... --conf-dir zoo_configs/cpu_small`.
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  policy_kwargs: "dict(latent_dim=64, mlp_dim=128, enc_dim=128, num_q=5, compile=True)"
