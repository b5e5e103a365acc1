# TDMPC-BC (the reference's actor_mode bc_sac): TD-MPC2's objective plus prior_coef * ||pi(z_t) - a_t||^2
# to the stored actions.
# Each entry of tdmpcpc2.yml beside this file (the CPU-sized settings) with policy_objective = tdmpc_bc, for
# `python -m sb3_tdmpc_pc2.experiments.compare --algos tdmpcpc2 tdmpc_bc ...`; with rl-zoo3's train the same is
# `--algo tdmpcpc2 --hyperparams policy_objective:"'tdmpc_bc'"`.
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  policy_objective: tdmpc_bc
