# TD-M(PC)^2 with half of the episodes collected by the nominal policy pi (the paper's Fig. 1).
# Each entry of tdmpcpc2.yml beside this file (the paper's settings) with nominal_policy_prob = 0.5, for
# `python -m sb3_tdmpc_pc2.experiments.compare --algos tdmpcpc2 tdmpcpc2_mix ...`; with rl-zoo3's train the same is
# `--algo tdmpcpc2 --hyperparams nominal_policy_prob:0.5`.
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  nominal_policy_prob: 0.5
