# AWAC-MPC (the reference's actor_mode awac): advantage-weighted likelihood of the stored actions.
# Each entry of tdmpcpc2.yml beside this file (the CPU-sized settings) with policy_objective = awac, for
# `python -m sb3_tdmpc_pc2.experiments.compare --algos tdmpcpc2 awac ...`; with rl-zoo3's train the same is
# `--algo tdmpcpc2 --hyperparams policy_objective:"'awac'"`.
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  policy_objective: awac
