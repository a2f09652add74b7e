name: pbt_refine
experiment_name: pbt_refine
started: '2026-12-24T06:23:06'
command:
- /work/main/.venv/bin/drs
- run
- experiments/pbt_refine.yaml
- --storage
- /work/main/runs
seed: 0
git_commit: cfeb543f2406c2904b1d32fd0fda564d2e044893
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
  XLA_FLAGS: --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1
experiment:
  run: PPO
  env: QuadrupedWalker-v0
  learner: lean
  sampler: lean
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
    evaluation_interval: 25
  stop:
    training_iteration: 1000
  checkpoint_config:
    checkpoint_frequency: 10
    checkpoint_at_end: true
    num_to_keep: 8
  entropy_convergence:
    window: 500
    threshold: 0.025
  num_samples: 4
  max_failures: 0
  scheduler:
    type: PopulationBasedTraining
    time_attr: training_iteration
    metric: evaluation/env_runners/episode_return_mean
    mode: max
    perturbation_interval: 50
    burn_in_period: 100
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
    start_from_base: true
  description: ''
sessions:
- started: '2026-12-24T06:23:06'
  ended: '2026-12-24T07:10:55'
  command:
  - /work/main/.venv/bin/drs
  - run
  - experiments/pbt_refine.yaml
  - --storage
  - /work/main/runs
  iterations_reached: 1000
outcome:
  recorded: '2026-12-24T07:10:55'
  trials:
    PPO_QuadrupedWalker-v0_7b5d3_00000_0_seed=0_2026-12-24_06-23-06:
      iterations: 1000
      entropy_converged_at: 500
      learner_update: jax+critic-process
      checkpoint: /work/main/runs/pbt_refine/PPO_QuadrupedWalker-v0_7b5d3_00000_0_seed=0_2026-12-24_06-23-06/checkpoint_000099
    PPO_QuadrupedWalker-v0_7b5d3_00001_1_seed=1_2026-12-24_06-23-06:
      iterations: 1000
      entropy_converged_at: 500
      learner_update: jax+critic-process
      checkpoint: /work/main/runs/pbt_refine/PPO_QuadrupedWalker-v0_7b5d3_00001_1_seed=1_2026-12-24_06-23-06/checkpoint_000099
    PPO_QuadrupedWalker-v0_7b5d3_00002_2_seed=2_2026-12-24_06-23-06:
      iterations: 1000
      entropy_converged_at: 500
      learner_update: jax+critic-process
      checkpoint: /work/main/runs/pbt_refine/PPO_QuadrupedWalker-v0_7b5d3_00002_2_seed=2_2026-12-24_06-23-06/checkpoint_000099
    PPO_QuadrupedWalker-v0_7b5d3_00003_3_seed=3_2026-12-24_06-23-06:
      iterations: 1000
      entropy_converged_at: 500
      learner_update: jax+critic-process
      checkpoint: /work/main/runs/pbt_refine/PPO_QuadrupedWalker-v0_7b5d3_00003_3_seed=3_2026-12-24_06-23-06/checkpoint_000093
