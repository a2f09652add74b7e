name: exp4
experiment_name: exp4
started: '2026-12-14T23:30:25'
command:
- /work/main/tuning/cli.py
- run
- experiments/thesis.yaml
- --storage
- runs
- --only
- exp4
- --max-concurrent
- '1'
seed: 0
git_commit: fc2ab2a17ec2757dd8257a8ddd93564517e4d2da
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
  learner: lean
  vf_clip: ppo2
  model_init: normc
  env: QuadrupedWalker-v0
  stop:
    training_iteration: 1000
  entropy_convergence:
    window: 500
    threshold: 0.025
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
    num_env_runners: 2
    num_envs_per_env_runner: 5
    num_cpus_per_env_runner: 0.5
    seed: 0
    env_config:
      reward: velocity
      velocity_dims: xy
      target_velocity: 4.0
      lidar: new
      penalty: static
      joint_acceleration_unit: per_step
      terrain: rough
outcome:
  recorded: '2026-12-15T04:34:50'
  trials:
    PPO_QuadrupedWalker-v0_56945_00000_0_2026-12-14_23-30-25:
      iterations: 1000
      entropy_converged_at: 500
      checkpoint: /work/main/runs/exp4/PPO_QuadrupedWalker-v0_56945_00000_0_2026-12-14_23-30-25/checkpoint_000099
sessions:
- started: '2026-12-14T23:30:25'
  ended: '2026-12-14T23:52:26'
  command:
  - /work/main/tuning/cli.py
  - run
  - experiments/thesis.yaml
  - --storage
  - runs
  - --only
  - exp4
  - --max-concurrent
  - '1'
  iterations_reached: 38
- started: '2026-12-15T00:19:18'
  ended: '2026-12-15T00:59:18'
  command:
  - .venv/bin/drs
  - resume
  - runs/exp4
  iterations_reached: 140
- started: '2026-12-15T00:59:33'
  ended: '2026-12-15T02:46:32'
  command:
  - .venv/bin/drs
  - resume
  - runs/exp4
  iterations_reached: 640
- started: '2026-12-15T02:48:32'
  ended: '2026-12-15T03:00:23'
  command:
  - .venv/bin/drs
  - resume
  - runs/exp4
  iterations_reached: 700
- started: '2026-12-15T03:29:05'
  ended: '2026-12-15T04:34:50'
  command:
  - .venv/bin/drs
  - resume
  - runs/exp4
  iterations_reached: 1000
sessions_note: 'Iterations 1-140 with the lean learner''s previous minibatch loop
  (forward and loss compiled, torch''s fused Adam); from 141 on with the compiled
  minibatch step (tuning/learner.py: minibatch_step; the same loss and Adam formula,
  rounding differs; Adam''s state carried over through the checkpoint). The KL coefficient
  is restored with the learner across every resume.'
