# PPO beside the CPU-sized TD-MPC family of this folder (`python -m sb3_tdmpc_pc2.experiments.compare
# --conf-dir zoo_configs/cpu_small --algos tdmpcpc2 tdmpc2 ppo`, or `python -m sb3_tdmpc_pc2.zoo train --algo ppo
# --env ENV --conf-file zoo_configs/cpu_small/ppo.yml`): the entries of zoo_configs/ppo.yml (SB3-zoo MuJoCo
# settings: observation/reward normalisation, PPO's standard rollout and update sizes) on this folder's budget,
# 100k steps (zoo_configs/ppo.yml: 2M). Only the budget differs.
default: &default
  policy: MlpPolicy
  n_timesteps: 100000
  normalize: true
  n_envs: 1
  n_steps: 2048
  batch_size: 64
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5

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
  n_timesteps: !!float 1e5
  n_envs: 4
  n_steps: 1024
  gamma: 0.9
  learning_rate: !!float 1e-3
