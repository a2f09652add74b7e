# The second PBT sweep of issue 30: PBT as a refinement of appendix A. The first sweep
# (experiments/pbt.yaml, results/pbt/) started each member from random hyperparameters, as
# in the PBT paper; in 1000 iterations none came back to appendix A's level (best member 3 %
# success under the protocol, appendix-A exp6 seed 0 73 %). Section 4.4 says PBT produced
# appendix A, so here every member starts from appendix A (the members differ in their seed)
# and PBT may move the hyperparameters from there:
#   drs run experiments/pbt_refine.yaml         # 4 members, 2 at a time on 2 cores
#   drs pbt-report runs/pbt_refine --out results/pbt_refine
# Everything else is experiments/pbt.yaml's (metric: the deterministic evaluation's return on
# 10 + 10 fixed worlds; a member whose critic collapsed is never a donor; unscaled), but the
# exploits are rarer: every 50 iterations after 100, not every 20 after 20. The first sweep
# exploited 46 times on a 20-episode score, and appendix-A exp6's success appears only after
# iteration 700 (results/exp6*/learning_curve.csv).

pbt_refine:
  base: pbt.yaml:pbt
  checkpoint_config:
    num_to_keep: 8  # interval / frequency + 2 at least: a donor's checkpoint must outlive an interval
  config:
    evaluation_interval: 25
  scheduler:
    start_from_base: true
    perturbation_interval: 50
    burn_in_period: 100
