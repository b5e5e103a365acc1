# TD-M(PC)² with the conservative threshold s = 10 (`scale_threshold`; the paper's default is 2): the prior is
# on only while the running Q scale S_q exceeds 10. The paper's Table 2 ablation value (s = 10 lifts humanoid-run
# from 241.9 to 424.7 and lowers h1hand-run from 503.9 to 228.2); run on quadruped-walk for issue 28.
algo: tdmpcpc2
base: tdmpcpc2.yml
hyperparams:
  scale_threshold: 10.0
