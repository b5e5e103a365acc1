# TD-M(PC)^2 with a quarter of the paper's policy constraint: each entry of tdmpcpc2.yml beside this file with
# prior_coef = 0.25 (the paper: 1.0). RESULTS.md's quadruped-walk test of whether the prior holds pi to a
# weak small-population planner: `python -m sb3_tdmpc_pc2.experiments.compare --algos tdmpcpc2_prior025 ...`; with
# rl-zoo3's train the same is `--algo tdmpcpc2 --hyperparams prior_coef:0.25`.
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  prior_coef: 0.25
