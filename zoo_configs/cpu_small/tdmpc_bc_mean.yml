# TDMPC-BC-mean (the paper's Fig. 4a): the squared error to the stored planner means instead of the actions.
# Each entry of tdmpcpc2.yml beside this file (the CPU-sized settings) with policy_objective = tdmpc_bc_mean, for
# `python -m sb3_tdmpc_pc2.experiments.compare --algos tdmpcpc2 tdmpc_bc_mean ...`; with rl-zoo3's train the same is
# `--algo tdmpcpc2 --hyperparams policy_objective:"'tdmpc_bc_mean'"`.
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  policy_objective: tdmpc_bc_mean
