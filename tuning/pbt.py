"""Population Based Training (section 4.4) from an experiment file's `scheduler` block.

    scheduler:
      type: PopulationBasedTraining
      metric: env_runners/episode_return_mean
      mode: max
      perturbation_interval: 10        # in units of time_attr (training_iteration)
      donor_min_explained_variance: 0.005  # members whose critic explains less are no donors
      start_from_base: false           # true: every member starts from the base config's values
      hyperparam_mutations:
        lr: {loguniform: [1.0e-5, 1.0e-3]}
        num_epochs: {choice: [5, 10, 20]}

Search spaces: {uniform: [low, high]}, {loguniform: [low, high]}, {randint: [low, high]}
(high exclusive), {choice: [values...]}. Every trial starts from values sampled from these
spaces (the mutated keys are taken out of the base config), as in the PBT paper; with
`start_from_base: true` every trial starts from the base config's values instead (the
members then differ only in their seed until the first exploit), which makes the sweep a
refinement of the base's hyperparameters. The block is validated with the rest of the
experiment (tuning/experiment.py).
"""

from typing import Any


def search_space(space: dict) -> Any:
    """A Tune search space. A choice is a plain list: PBT then perturbs it to a neighbouring
    value, where a tune.choice would be multiplied by the perturbation factor."""
    from ray import tune

    kind, args = next(iter(space.items()))
    if kind == "choice":
        return list(args)
    return {"uniform": tune.uniform, "loguniform": tune.loguniform, "randint": tune.randint}[kind](*args)


class KeepInsideSpaces:
    """PBT's custom_explore_fn: Tune perturbs a continuous value by a factor (1.2 or 0.8)
    without regard to its space, which takes lambda past 1. Clip back into [low, high]."""

    def __init__(self, mutations: dict[str, dict]) -> None:
        self.bounds = {
            key: (kind, *args)
            for key, space in mutations.items()
            for kind, args in space.items()
            if kind != "choice"
        }

    def __call__(self, config: dict) -> dict:
        for key, (kind, low, high) in self.bounds.items():
            if key in config:
                value = min(max(config[key], low), high)
                config[key] = min(round(value), high - 1) if kind == "randint" else value
        return config


def build_scheduler(block: dict):
    """SynchronousPBT from the block. A metric of the evaluation during training is only in
    the iterations that evaluate (validation makes every perturbation point one of them):
    Tune is told not to require it in the others."""
    options = {k: v for k, v in block.items() if k not in ("type", "hyperparam_mutations", "start_from_base")}
    if "perturbation_factors" in options:
        options["perturbation_factors"] = tuple(options["perturbation_factors"])
    mutations = block["hyperparam_mutations"]
    from tuning.pbt_block import EVALUATION_PREFIX
    from tuning.synchronous_pbt import SynchronousPBT

    return SynchronousPBT(
        require_attrs=not block["metric"].startswith(EVALUATION_PREFIX),
        hyperparam_mutations={k: search_space(v) for k, v in mutations.items()},
        custom_explore_fn=KeepInsideSpaces(mutations),
        **options,
    )
