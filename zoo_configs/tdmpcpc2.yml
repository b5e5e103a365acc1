# TD-M(PC)^2 hyperparameters for rl-zoo3 (`python -m sb3_tdmpc_pc2.zoo train --algo tdmpcpc2 --env ENV`).
# The paper's settings (Table 1), which are also TDMPCPC2's constructor defaults: 5M-parameter world model,
# UTD 1, 2M environment steps. Unset keys (discount, learning_starts, iterations) follow the env:
# discount from the episode length, learning_starts = max(1000, 5 L), 8 MPPI iterations when action_dim >= 20.
default: &default
  policy: TDMPCPolicy
  n_timesteps: !!float 2e6
  model_size: 5
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 256
  tau: 0.01
  horizon: 3
  num_samples: 512
  num_elites: 64
  num_pi_trajs: 24
  temperature: 0.5
  prior_coef: 1.0
  scale_threshold: 2.0
  entropy_coef: !!float 1e-4

# === DeepMind Control (TD-MPC2 protocol, action repeat 2) ===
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
dog-stand:
  <<: *default
dog-walk:
  <<: *default
dog-trot:
  <<: *default
dog-run:
  <<: *default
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
humanoid-stand:
  <<: *default
humanoid-walk:
  <<: *default
humanoid-run:
  <<: *default
humanoid-run-pure-state:
  <<: *default
humanoid-cmu-stand:
  <<: *default
humanoid-cmu-walk:
  <<: *default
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

# === H1-hand locomotion suite (HumanoidBench) ===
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

# === A quick CPU demo on a classic-control task (not the paper's settings: a tiny model and planner) ===
Pendulum-v1:
  <<: *default
  n_timesteps: 5000
  learning_starts: 500
  pretrain_steps: 200
  batch_size: 64
  num_samples: 64
  num_elites: 8
  num_pi_trajs: 4
  iterations: 3
  policy_kwargs: "dict(latent_dim=64, mlp_dim=128, enc_dim=64, num_q=2)"
