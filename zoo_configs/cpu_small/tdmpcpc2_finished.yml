# tdmpcpc2 whose replay buffer samples only finished episodes, as the reference's buffer (which receives whole
# episodes) does: the loop difference tested in results/quadruped-walk/reference_loop (issue 28).
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  replay_buffer_kwargs: "dict(finished_episodes_only=True)"
