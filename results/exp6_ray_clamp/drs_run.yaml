name: exp6
started: '2026-12-14T01:46:25'
command:
- .venv/bin/drs
- run
- experiments/thesis.yaml
- --only
- exp6
- --set
- stop.time_total_s=3300
- --storage
- runs
seed: 0
git_commit: aeb5102a6f3a5836d14f701437c85498fb81db26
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
  stop:
    training_iteration: 1000
    entropy_convergence:
      window: 500
      threshold: 0.025
    time_total_s: 3300
  checkpoint_config:
    checkpoint_frequency: 10
    checkpoint_at_end: true
    num_to_keep: 5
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
    num_env_runners: 1
    num_envs_per_env_runner: 1
    seed: 0
    env_config:
      reward: velocity
      velocity_dims: x
      target_velocity: 4.0
      lidar: new
      penalty: drs
      terrain: rough
