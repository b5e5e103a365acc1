# TD-MPC2 with the reference's Q dropout: the Q heads drop units at every call (online and target heads, TD
# targets, the planner, value estimates), `q_dropout='always'`, as the reference code and TD-MPC2's published
# runs; the default `'train'` drops only in the online heads while updating (docs/algorithms/tdmpcpc2.md).
# Everything else is `tdmpc2.yml`'s: `policy_kwargs` is that file's, with `q_dropout` added (a variant's
# `hyperparams` replace whole keys). Run on quadruped-walk for issue 44.
algo: tdmpc2
base: tdmpc2.yml
hyperparams:
  policy_kwargs: "dict(latent_dim=32, mlp_dim=64, enc_dim=64, num_q=2, compile=True, q_dropout='always')"
