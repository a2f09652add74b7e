name: exp1
experiment_name: exp1
started: '2026-12-24T18:54:56'
command:
- /work/main/.venv/bin/drs
- run
- experiments/thesis.yaml
- --only
- exp1
- --seeds
- '3'
- --storage
- /work/main/runs
seed: 3
git_commit: 17335044d93dc02cbdd616d9da86b6947d394b26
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
    num_env_runners: 2
    num_envs_per_env_runner: 5
    num_cpus_per_env_runner: 0.5
    seed: 3
    env_config:
      reward: velocity
      velocity_dims: xy
      target_velocity: 2.0
      lidar: old
      penalty: static
      joint_acceleration_unit: per_step
      terrain: rough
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
- started: '2026-12-24T18:54:56'
  ended: '2026-12-24T19:28:40'
  command:
  - /work/main/.venv/bin/drs
  - run
  - experiments/thesis.yaml
  - --only
  - exp1
  - --seeds
  - '3'
  - --storage
  - /work/main/runs
  iterations_reached: 1000
outcome:
  recorded: '2026-12-24T19:28:40'
  trials:
    PPO_QuadrupedWalker-v0_82ac6_00000_0_2026-12-24_18-54-56:
      iterations: 1000
      entropy_converged_at: 500
      learner_update: jax+critic-process
      checkpoint: /work/main/runs/seed3/exp1/PPO_QuadrupedWalker-v0_82ac6_00000_0_2026-12-24_18-54-56/checkpoint_000099
