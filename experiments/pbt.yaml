# Section 4.4: the PPO hyperparameters tuned with Ray Tune's Population Based Training
# (figure 4.15), on the DRS task (experiment 6). Unscaled, unlike the thesis's reward x 5:
# with it no critic learned in 100 iterations (docs/fidelity.md, "The PBT sweep runs
# unscaled"); --set env_config.reward_scale=5.0 runs the thesis's.
#   drs run experiments/pbt.yaml            # 4 trials, 2 at a time on 2 cores
#   drs pbt-report runs/pbt                 # figure, perturbation table, best config
# The whole population exists from the start; as many members train at a time as the CPUs
# hold (one each here), the others wait PAUSED at the perturbation point, where synchronous
# PBT compares all four. On a cluster, scale by configuration alone, e.g.:
#   drs run experiments/pbt.yaml --set num_samples=16 --set num_env_runners=4

pbt:
  base: thesis.yaml:exp6  # appendix-A PPO, DRS environment; the keys below change it
  num_samples: 4  # population size; no max_concurrent_trials: Tune would create only that many
  stop:
    training_iteration: 1000  # the thesis's budget: exp6's success appeared after iteration 840
  checkpoint_config:
    checkpoint_frequency: 10  # a checkpoint at every perturbation: exploits need one
  config:
    num_env_runners: 0  # sample in the trial's own process: one CPU a trial, 2 at a time on 2 cores
    # The deterministic policy on 10 + 10 fixed worlds (terrain seeds 5000-5009, rough and
    # flat) every 20 iterations: what PBT selects on. Each perturbation point evaluates.
    evaluation_interval: 20
  scheduler:
    type: PopulationBasedTraining
    time_attr: training_iteration
    # The evaluation's return, not the training episodes': those are the stochastic policy's,
    # noisy, and favoured members whose critic explained nothing (results/pbt/, session 14).
    # A member whose critic has collapsed is never a donor (tuning/synchronous_pbt.py).
    metric: evaluation/env_runners/episode_return_mean
    mode: max
    perturbation_interval: 20  # iterations; a multiple of evaluation_interval
    burn_in_period: 20
    quantile_fraction: 0.25
    resample_probability: 0.25
    perturbation_factors: [1.2, 0.8]
    synch: true  # with 2 of 4 trials running at a time, asynchronous PBT skipped exploits
    hyperparam_mutations:
      lr: {loguniform: [1.0e-5, 1.0e-3]}
      lambda: {uniform: [0.9, 1.0]}
      clip_param: {uniform: [0.1, 0.4]}
      entropy_coeff: {loguniform: [1.0e-5, 1.0e-2]}
      vf_loss_coeff: {uniform: [0.3, 1.0]}
      kl_target: {loguniform: [0.003, 0.03]}
      num_epochs: {choice: [5, 10, 20, 30]}
      minibatch_size: {choice: [20, 64, 128, 256]}
