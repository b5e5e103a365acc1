# tdmpcpc2 on a 2-core CPU: the DeepMind Control evidence run of RESULTS.md
# (`python -m sb3_tdmpc_pc2.experiments.compare ... --conf-dir zoo_configs/cpu_small`).
# What differs from the paper's settings is only what makes 100k steps fit in ~30 min on one CPU core:
# a small world model (latent 32, hidden 64, 2 Q heads; the paper: 5M parameters, latent 512, hidden 512,
# 5 Q heads), batch 64 (the paper: 256) and a small MPPI population (64 samples, 8 elites, 4 pi
# trajectories, 3 iterations; the paper: 512, 64, 24, 6), with the hot paths compiled (torch.compile).
# Everything else is the paper's default: horizon 3, lr 3e-4, tau 0.01, temperature 0.5, discount and
# seed phase from the episode length (0.99, 2500 random steps followed by 2500 updates), UTD 1,
# prior_coef 1.0, scale_threshold 2, entropy_coef 1e-4.
default: &default
  policy: TDMPCPolicy
  n_timesteps: 100000
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 64
  tau: 0.01
  horizon: 3
  num_samples: 64
  num_elites: 8
  num_pi_trajs: 4
  iterations: 3
  temperature: 0.5
  prior_coef: 1.0
  scale_threshold: 2.0
  entropy_coef: !!float 1e-4
  policy_kwargs: "dict(latent_dim=32, mlp_dim=64, enc_dim=64, num_q=2, compile=True)"

# DeepMind Control: every task the envs register (seed phase and burst from the episode length).
acrobot-swingup:
  <<: *default
acrobot-swingup-sparse:
  <<: *default
cup-catch:
  <<: *default
cartpole-balance:
  <<: *default
cartpole-balance-sparse:
  <<: *default
cartpole-swingup:
  <<: *default
cartpole-swingup-sparse:
  <<: *default
cartpole-two-poles:
  <<: *default
cartpole-three-poles:
  <<: *default
cheetah-run:
  <<: *default
# dog-stand: 38-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
dog-stand:
  <<: *default
# dog-walk: 38-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
dog-walk:
  <<: *default
# dog-trot: 38-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
dog-trot:
  <<: *default
# dog-run: 38-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
dog-run:
  <<: *default
# dog-fetch: 38-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
dog-fetch:
  <<: *default
finger-spin:
  <<: *default
finger-turn-easy:
  <<: *default
finger-turn-hard:
  <<: *default
fish-upright:
  <<: *default
fish-swim:
  <<: *default
hopper-stand:
  <<: *default
hopper-hop:
  <<: *default
# humanoid-stand: 21-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
humanoid-stand:
  <<: *default
# humanoid-walk: 21-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
humanoid-walk:
  <<: *default
# humanoid-run: 21-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
humanoid-run:
  <<: *default
# humanoid-run-pure-state: 21-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
humanoid-run-pure-state:
  <<: *default
# humanoid-cmu-stand: 56-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
humanoid-cmu-stand:
  <<: *default
# humanoid-cmu-walk: 56-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
humanoid-cmu-walk:
  <<: *default
# humanoid-cmu-run: 56-D actions; the paper's 5M model is far larger than this one and 64 MPPI samples cover
# such an action space thinly. More capacity is needed for the published returns (e.g. model_size 5).
humanoid-cmu-run:
  <<: *default
lqr-lqr-2-1:
  <<: *default
lqr-lqr-6-2:
  <<: *default
manipulator-bring-ball:
  <<: *default
manipulator-bring-peg:
  <<: *default
manipulator-insert-ball:
  <<: *default
manipulator-insert-peg:
  <<: *default
pendulum-swingup:
  <<: *default
pointmass-easy:
  <<: *default
pointmass-hard:
  <<: *default
quadruped-walk:
  <<: *default
quadruped-run:
  <<: *default
quadruped-escape:
  <<: *default
quadruped-fetch:
  <<: *default
reacher-easy:
  <<: *default
reacher-hard:
  <<: *default
stacker-stack-2:
  <<: *default
stacker-stack-4:
  <<: *default
swimmer-swimmer6:
  <<: *default
swimmer-swimmer15:
  <<: *default
walker-stand:
  <<: *default
walker-walk:
  <<: *default
walker-run:
  <<: *default

# H1-hand (151-D observations, 61-D actions; HumanoidBench's TD-MPC2 ran the 5M model for 2M steps). This small
# model needs more capacity for the published returns; it is for trying the suite on a CPU and for smoke runs.
h1hand-stand:
  <<: *default
h1hand-walk:
  <<: *default
h1hand-run:
  <<: *default
h1hand-reach:
  <<: *default
h1hand-hurdle:
  <<: *default
h1hand-crawl:
  <<: *default
h1hand-maze:
  <<: *default
h1hand-sit_simple:
  <<: *default
h1hand-sit_hard:
  <<: *default
h1hand-balance_simple:
  <<: *default
h1hand-balance_hard:
  <<: *default
h1hand-stair:
  <<: *default
h1hand-slide:
  <<: *default
h1hand-pole:
  <<: *default

# Gymnasium's Pendulum-v1 (200-step episodes).
Pendulum-v1:
  <<: *default
