# BC, beta = infinity (the reference's actor_mode bc): pi clones the planner's Gaussian, no Q term.
# Each entry of tdmpcpc2.yml beside this file (the CPU-sized settings) with policy_objective = bc, for
# `python -m sb3_tdmpc_pc2.experiments.compare --algos tdmpcpc2 bc ...`; with rl-zoo3's train the same is
# `--algo tdmpcpc2 --hyperparams policy_objective:"'bc'"`.
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  policy_objective: bc
