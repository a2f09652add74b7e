name: pbt
experiment_name: pbt
started: '2026-12-15T19:11:43'
command:
- .venv/bin/drs
- run
- experiments/pbt.yaml
seed: 0
git_commit: 0ead81391971359a2b36f926012aced195c38691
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
    num_env_runners: 0
    num_envs_per_env_runner: 5
    num_cpus_per_env_runner: 0.5
    seed: 0
    env_config:
      reward: velocity
      velocity_dims: x
      target_velocity: 4.0
      lidar: new
      penalty: drs
      joint_acceleration_unit: per_step
      terrain: rough
      reward_scale: 5.0
  stop:
    training_iteration: 300
  checkpoint_config:
    checkpoint_frequency: 10
    checkpoint_at_end: true
    num_to_keep: 5
  entropy_convergence:
    window: 500
    threshold: 0.025
  num_samples: 4
  max_failures: 0
  scheduler:
    type: PopulationBasedTraining
    time_attr: training_iteration
    metric: env_runners/episode_return_mean
    mode: max
    perturbation_interval: 10
    burn_in_period: 10
    quantile_fraction: 0.25
    resample_probability: 0.25
    perturbation_factors:
    - 1.2
    - 0.8
    synch: true
    hyperparam_mutations:
      lr:
        loguniform:
        - 1.0e-05
        - 0.001
      lambda:
        uniform:
        - 0.9
        - 1.0
      clip_param:
        uniform:
        - 0.1
        - 0.4
      entropy_coeff:
        loguniform:
        - 1.0e-05
        - 0.01
      vf_loss_coeff:
        uniform:
        - 0.3
        - 1.0
      kl_target:
        loguniform:
        - 0.003
        - 0.03
      num_epochs:
        choice:
        - 5
        - 10
        - 20
        - 30
      minibatch_size:
        choice:
        - 20
        - 64
        - 128
        - 256
  description: ''
sessions:
- started: '2026-12-15T19:11:43'
  ended: '2026-12-15T20:29:24'
  command:
  - .venv/bin/drs
  - run
  - experiments/pbt.yaml
  iterations_reached: 300
outcome:
  recorded: '2026-12-15T20:29:24'
  trials:
    PPO_QuadrupedWalker-v0_5d65c_00000_0_seed=0_2026-12-15_19-11-43:
      iterations: 300
      entropy_converged_at: -1
      checkpoint: /work/main/runs/pbt/PPO_QuadrupedWalker-v0_5d65c_00000_0_seed=0_2026-12-15_19-11-43/checkpoint_000029
    PPO_QuadrupedWalker-v0_5d65c_00001_1_seed=1_2026-12-15_19-11-43:
      iterations: 300
      entropy_converged_at: -1
      checkpoint: /work/main/runs/pbt/PPO_QuadrupedWalker-v0_5d65c_00001_1_seed=1_2026-12-15_19-11-43/checkpoint_000029
    PPO_QuadrupedWalker-v0_5d65c_00002_2_seed=2_2026-12-15_19-11-43:
      iterations: 300
      entropy_converged_at: -1
      checkpoint: /work/main/runs/pbt/PPO_QuadrupedWalker-v0_5d65c_00002_2_seed=2_2026-12-15_19-11-43/checkpoint_000028
    PPO_QuadrupedWalker-v0_5d65c_00003_3_seed=3_2026-12-15_19-11-43:
      iterations: 300
      entropy_converged_at: -1
      checkpoint: /work/main/runs/pbt/PPO_QuadrupedWalker-v0_5d65c_00003_3_seed=3_2026-12-15_19-11-43/checkpoint_000021
