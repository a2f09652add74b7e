# Best PBT trial 3 of pbt: env_runners/episode_return_mean = -1895.44 at iteration 300.
# Paste under an experiment's `config:`.
lr: 1.3445025474369764e-05
lambda: 1.0
clip_param: 0.34802497551958356
entropy_coeff: 1.5417410644481155e-05
vf_loss_coeff: 0.3644633338184404
kl_target: 0.012928174341739576
num_epochs: 10
minibatch_size: 128
