# The experiments of tables 4.1-4.3, in RLlib/Tune's experiment layout:
#   name: {run, env, stop, config, checkpoint_config, ...}
# `x-` keys hold the shared parts (YAML anchors); every experiment is the shared PPO set-up
# plus its diff. Run one with:  drs run experiments/thesis.yaml --only exp6
# Which entry is which row: experiments/README.md.

x-env: &env  # eq. 4.5 reward, old LIDAR, static penalty, target [v_x*, 0] (experiments 1-4)
  reward: velocity
  velocity_dims: xy
  target_velocity: 4.0
  lidar: old
  penalty: static
  joint_acceleration_unit: per_step  # q-double-dot of eq. 4.5: change of joint velocity per step (docs/fidelity.md)
  terrain: rough  # training terrain (section 4.3.2); evaluation uses rough and flat

x-ppo-config: &ppo_config  # appendix A.1, RLlib's new API stack names
  _model_config:
    fcnet_hiddens: [256, 256]
    fcnet_activation: tanh
  lr: 0.00005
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
  # Sampling (benchmarks/train_speed.py, BENCHMARKS.md): 2 env runners x 5 envs each, 2000
  # steps per round, two rounds per batch. Sampling and learning alternate, so each runner
  # reserves half a CPU: the trial fits 2 cores. On a cluster: num_cpus_per_env_runner=1.
  num_env_runners: 2
  num_envs_per_env_runner: 5
  num_cpus_per_env_runner: 0.5
  seed: 0

x-experiment: &experiment
  run: PPO
  learner: lean  # RLlib's PPO loss with less per-minibatch overhead (tuning/learner.py); or rllib
  #   Its update: two XLA programs, the value function's in a second process while the policy's
  #   runs (the core the runners leave idle); config.learner_config_dict.critic_process: false
  #   runs both in the trial's process, with the same numbers (BENCHMARKS.md, sessions 20-21).
  sampler: lean  # RLlib's env runner without its per-step connector calls (tuning/sampler.py); or rllib
  vf_clip: ppo2  # vf_clip_param as the thesis's RLlib meant it (tuning/learner.py); or ray
  model_init: normc  # initial weights as the thesis's RLlib drew them (tuning/model.py); or torch
  env: QuadrupedWalker-v0
  stop:
    training_iteration: 1000  # N_train: what ends a thesis experiment (sections 4.2.2.1, 4.5)
    # entropy_converged: true  # opt-in: also stop when algorithm 4 fires (it fires at 500
    #                            for any entropy falling slower than 0.025/iteration)
  entropy_convergence: {window: 500, threshold: 0.025}  # algorithm 4, appendix A.2: reported as
  #                                                      drs/entropy_converged_at every iteration
  checkpoint_config:
    checkpoint_frequency: 10
    checkpoint_at_end: true
    num_to_keep: 5

baseline:  # eq. 4.1-4.2, target v_x* = 2
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, reward: baseline, target_velocity: 2.0}

exp1:  # table 4.1: target [2, 0]
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, target_velocity: 2.0}

exp2:  # tables 4.1, 4.2: target [4, 0]
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, target_velocity: 4.0}

exp3:  # table 4.1: target [5, 0]
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, target_velocity: 5.0}

exp4:  # table 4.2: new LIDAR
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, lidar: new}

exp5:  # table 4.3: new LIDAR, v_x* = 4 (x-velocity only)
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, lidar: new, velocity_dims: x}

exp6:  # table 4.3: DRS
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, lidar: new, velocity_dims: x, penalty: drs}

pbt_best:  # exp6 with the PBT sweep's best member's final hyperparameters (results/pbt/, issue 30):
  #          member 0 of `drs run experiments/pbt.yaml` (4 x 1000 iterations, unscaled reward),
  #          the highest evaluation return at iteration 1000 (257.7 on 10 + 10 fixed worlds)
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, lidar: new, velocity_dims: x, penalty: drs}
    lr: 8.092210751163567e-05
    lambda: 1.0
    clip_param: 0.37758881410425216
    entropy_coeff: 9.660473697732167e-05
    vf_loss_coeff: 0.5759041072312405
    kl_target: 0.0031813921742334435
    num_epochs: 10
    minibatch_size: 64

pbt_refine_best:  # exp6 with the refinement sweep's best member's final hyperparameters
  #                 (results/pbt_refine/, issue 30): member 1 of `drs run experiments/pbt_refine.yaml`
  #                 (4 x 1000 iterations, every member from appendix A), the highest evaluation
  #                 return at iteration 1000 (326.9 on 10 + 10 fixed worlds)
  <<: *experiment
  config:
    <<: *ppo_config
    env_config: {<<: *env, lidar: new, velocity_dims: x, penalty: drs}
    lr: 5.12719208914021e-05
    lambda: 0.9
    clip_param: 0.331776
    entropy_coeff: 3.818769379090103e-05
    vf_loss_coeff: 1.0
    kl_target: 0.007698940029900995
    num_epochs: 10
    minibatch_size: 256

pbt_refine_replay:  # exp6 with the refinement sweep's selected member's hyperparameter
  #                   schedule replayed from scratch (its final values alone, pbt_refine_best,
  #                   did not reach it): appendix A until iteration 100, then each change of
  #                   results/pbt_refine/pbt_policies/member1.txt at its iteration; no weights copied
  <<: *experiment
  scheduler:
    type: PopulationBasedTrainingReplay
    policy_file: results/pbt_refine/pbt_policies/member1.txt
  config:
    <<: *ppo_config
    env_config: {<<: *env, lidar: new, velocity_dims: x, penalty: drs}
