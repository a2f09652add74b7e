# Best PBT trial 1 of pbt_refine: evaluation/env_runners/episode_return_mean = 326.94 at iteration 1000.
# Paste under an experiment's `config:`.
lr: 5.12719208914021e-05
lambda: 0.9
clip_param: 0.331776
entropy_coeff: 3.818769379090103e-05
vf_loss_coeff: 1.0
kl_target: 0.007698940029900995
num_epochs: 10
minibatch_size: 256
