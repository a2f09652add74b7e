name: exp5
experiment_name: exp5
started: '2026-12-17T21:15:49'
command:
- .venv/bin/drs
- run
- experiments/thesis.yaml
- --only
- exp5
- --set
- seed=2
- --storage
- runs/seed2
- --restore
- results/exp5_seed2/checkpoint_000035
seed: 2
git_commit: 6fdc7853322e808d8e2acdb9cb2b02cb0ee39153
python: 3.11.7
host: vm
packages:
  ray: 2.61.0
  torch: 2.13.0+cpu
  gymnasium: 1.2.2
  pymunk: 7.4.0
  numpy: 2.4.6
  drs-quadruped: 0.1.0
threads:
  OMP_NUM_THREADS: '1'
  MKL_NUM_THREADS: '1'
experiment:
  run: PPO
  env: QuadrupedWalker-v0
  learner: lean
  vf_clip: ppo2
  model_init: normc
  config:
    _model_config:
      fcnet_hiddens:
      - 256
      - 256
      fcnet_activation: tanh
    lr: 5.0e-05
    lambda: 0.95
    gamma: 0.99
    vf_loss_coeff: 0.62
    entropy_coeff: 0.00045
    clip_param: 0.3
    kl_coeff: 1.0
    kl_target: 0.01
    vf_clip_param: 10.0
    minibatch_size: 20
    num_epochs: 20
    train_batch_size: 4000
    rollout_fragment_length: 200
    num_env_runners: 2
    num_envs_per_env_runner: 5
    num_cpus_per_env_runner: 0.5
    seed: 2
    env_config:
      reward: velocity
      velocity_dims: x
      target_velocity: 4.0
      lidar: new
      penalty: static
      joint_acceleration_unit: per_step
      terrain: rough
    learner_config_dict:
      restore_from: /work/main/results/exp5_seed2/checkpoint_000035
      entropy_convergence:
        window: 500
        threshold: 0.025
      vf_clip: ppo2
  stop:
    training_iteration: 1000
  checkpoint_config:
    checkpoint_frequency: 10
    checkpoint_at_end: true
    num_to_keep: 5
  entropy_convergence:
    window: 500
    threshold: 0.025
  num_samples: 1
  max_failures: 0
  description: ''
sessions:
- started: '2026-12-15T18:11:49'
  ended: '2026-12-15T18:26:58'
  command:
  - .venv/bin/drs
  - run
  - experiments/thesis.yaml
  - --only
  - exp5
  - --set
  - seed=2
  - --storage
  - runs/seed2
  iterations_reached: 70
- started: '2026-12-15T18:46:21'
  ended: '2026-12-15T19:02:16'
  command:
  - .venv/bin/drs
  - resume
  - runs/seed2/exp5
  iterations_reached: 136
- started: '2026-12-15T20:42:13'
  ended: '2026-12-15T21:19:16'
  command:
  - .venv/bin/drs
  - resume
  - runs/seed2/exp5
  iterations_reached: 275
- started: '2026-12-15T21:21:01'
  ended: '2026-12-15T21:35:57'
  command:
  - .venv/bin/drs
  - resume
  - runs/seed2/exp5
  iterations_reached: 335
- started: '2026-12-17T21:15:49'
  ended: '2026-12-17T21:25:07'
  command:
  - .venv/bin/drs
  - run
  - experiments/thesis.yaml
  - --only
  - exp5
  - --set
  - seed=2
  - --storage
  - runs/seed2
  - --restore
  - results/exp5_seed2/checkpoint_000035
  iterations_reached: 355
- started: '2026-12-17T23:20:38'
  ended: '2026-12-17T23:20:51'
  command:
  - .venv/bin/drs
  - resume
  - runs/seed2/exp5
  iterations_reached: 355
- started: '2026-12-17T23:26:08'
  ended: '2026-12-17T23:43:06'
  command:
  - .venv/bin/drs
  - resume
  - runs/seed2/exp5
  iterations_reached: 407
- started: '2026-12-18T00:25:43'
  ended: '2026-12-18T02:28:05'
  command:
  - .venv/bin/drs
  - resume
  - runs/seed2/exp5
  iterations_reached: 1000
outcome:
  recorded: '2026-12-18T02:28:05'
  trials:
    PPO_QuadrupedWalker-v0_087fa_00000_0_2026-12-17_21-15-49:
      iterations: 1000
      entropy_converged_at: 500
      checkpoint: /work/main/runs/seed2/exp5/PPO_QuadrupedWalker-v0_087fa_00000_0_2026-12-17_21-15-49/checkpoint_000068
