# TD-MPC2 with half of the episodes collected by the nominal policy pi (the paper's Fig. 1).
# Each entry of tdmpc2.yml beside this file (the CPU-sized settings) with nominal_policy_prob = 0.5, for
# `python -m sb3_tdmpc_pc2.experiments.compare --algos tdmpc2 tdmpc2_mix ...`; with rl-zoo3's train the same is
# `--algo tdmpc2 --hyperparams nominal_policy_prob:0.5`.
algo: tdmpc2
base: tdmpc2.yml
hyperparams:
  nominal_policy_prob: 0.5
