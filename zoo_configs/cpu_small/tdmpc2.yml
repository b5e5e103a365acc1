# tdmpc2 on a 2-core CPU: the DeepMind Control evidence run of RESULTS.md
# (`python -m sb3_tdmpc_pc2.compare ... --conf-dir zoo_configs/cpu_small`).
# What differs from the paper's settings is only what makes 100k steps fit in ~30 min on one CPU core:
# a small world model (latent 32, hidden 64, 2 Q heads; the paper: 5M parameters, latent 512, hidden 512,
# 5 Q heads), batch 64 (the paper: 256) and a small MPPI population (64 samples, 8 elites, 4 pi
# trajectories, 3 iterations; the paper: 512, 64, 24, 6), with the hot paths compiled (torch.compile).
# Everything else is the paper's default: horizon 3, lr 3e-4, tau 0.01, temperature 0.5, discount and
# seed phase from the episode length (0.99, 2500 random steps followed by 2500 updates), UTD 1,
# prior_coef 0.0, scale_threshold 2, entropy_coef 1e-4.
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
  prior_coef: 0.0
  scale_threshold: 2.0
  entropy_coef: !!float 1e-4
  policy_kwargs: "dict(latent_dim=32, mlp_dim=64, enc_dim=64, num_q=2, compile=True)"

cartpole-swingup:
  <<: *default
