name: exp6
started: '2026-12-14T18:08:13'
command:
- /work/main/.venv/bin/drs
- run
- experiments/thesis.yaml
- --only
- exp6
- --storage
- runs/cmp_per_step
- --set
- env_config.joint_acceleration_unit=per_step
seed: 0
git_commit: 07512023bbb7f048bfced90a3113770c4c272d74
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
      velocity_dims: x
      target_velocity: 4.0
      lidar: new
      penalty: drs
      terrain: rough
      joint_acceleration_unit: per_step
outcome:
  recorded: '2026-12-14T23:16:27'
  trials:
    PPO_QuadrupedWalker-v0_53fa1_00000_0_2026-12-14_18-08-13:
      iterations: 1000
      entropy_converged_at: 500
      checkpoint: /work/main/runs/cmp_per_step/exp6/PPO_QuadrupedWalker-v0_53fa1_00000_0_2026-12-14_18-08-13/checkpoint_000099
experiment_name: exp6
sessions:
- started: '2026-12-14T18:08:50'
  ended: '2026-12-14T18:30:41'
  command:
  - drs
  - run
  - experiments/thesis.yaml
  - --only
  - exp6
  - --storage
  - runs/cmp_per_step
  - --set
  - env_config.joint_acceleration_unit=per_step
  iterations: 1-50
  learner: rllib per-minibatch path (0751202)
- started: '2026-12-14T18:32:58'
  ended: '2026-12-14T19:30:59'
  command:
  - drs
  - resume
  - runs/cmp_per_step/exp6
  iterations: 51-250
  learner: own minibatch loop (042fa76)
- started: '2026-12-14T19:40:22'
  ended: '2026-12-14T20:30:11'
  command:
  - drs
  - resume
  - runs/cmp_per_step/exp6
  iterations: 251-420
- started: '2026-12-14T20:34:20'
  ended: '2026-12-14T20:44:27'
  command:
  - drs
  - resume
  - runs/cmp_per_step/exp6
  iterations: 421-460
- started: '2026-12-14T21:08:39'
  ended: '2026-12-14T23:16:25'
  command:
  - drs
  - resume
  - runs/cmp_per_step/exp6
  iterations: 461-1000
  session: fifth
sessions_note: derived from the trial result.json (restarts and gaps of over 60 s
  between iterations); the KL coefficient restarted at 1.0 at iterations 51, 251,
  421 and 461 (it was not in the learner state then)
