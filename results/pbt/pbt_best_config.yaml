# Best PBT trial 0 of pbt: evaluation/env_runners/episode_return_mean = 257.67 at iteration 1000.
# Paste under an experiment's `config:`.
lr: 8.092210751163567e-05
lambda: 1.0
clip_param: 0.37758881410425216
entropy_coeff: 9.660473697732167e-05
vf_loss_coeff: 0.5759041072312405
kl_target: 0.0031813921742334435
num_epochs: 10
minibatch_size: 64
