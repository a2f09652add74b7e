"""A collapsed critic, told while it happens: pure numbers, below the stopper
(tuning/stoppers.py) and the callback that reports it (tuning/callbacks.py).

A critic that explains none of the return's variance gives PPO a constant baseline. In
the thirteen committed learning curves (results/*/learning_curve.csv, measured in session
15) the critic's explained variance over the batch stays below 0.005 at the start for 2-100
iterations and, after iteration 100, for at most 2 iterations in a row, except in exp5
seed 2, whose critic never learned: below 0.005 for all 1000 iterations (docs/fidelity.md).
So a critic counts as collapsed once its explained variance has stayed below THRESHOLD for
WINDOW iterations in a row after iteration AFTER: exp5 seed 2 at iteration 150, no other.
Later campaigns added more such curves (tests/test_collapse.py, COLLAPSED_BY_150; RESULTS.md,
"Where the critic collapses", analysis/collapses.py).
"""

from dataclasses import dataclass

from tuning.entropy import result_value

EXPLAINED_VARIANCE_PATH = ("learners", "default_policy", "vf_explained_var_batch")
THRESHOLD, WINDOW, AFTER = 0.005, 50, 100
NOT_COLLAPSED = -1  # drs/critic_collapsed_at until the critic counts as collapsed


def result_explained_variance(result: dict) -> float | None:
    """The critic's explained variance over the batch in a training result."""
    return result_value(result, EXPLAINED_VARIANCE_PATH)


@dataclass
class CriticCollapse:
    """The run of iterations after AFTER with explained variance below THRESHOLD, and the
    iteration at which it reached WINDOW (NOT_COLLAPSED until then), for as long as it
    lasts: a critic that explains again is no longer collapsed. One committed curve came
    back on its own (exp4 seed 2, collapsed from iteration 101, explaining 0.5-0.9 from 903),
    and a PBT exploit brings the donor's critic (session 22: a pbt_refine member flagged at
    150 kept the flag while its copied critic explained 0.4-0.9)."""

    threshold: float = THRESHOLD
    window: int = WINDOW
    after: int = AFTER
    low_run: int = 0
    collapsed_at: int = NOT_COLLAPSED

    def update(self, iteration: int, explained_variance: float) -> dict[str, int]:
        low = iteration > self.after and explained_variance < self.threshold
        self.low_run = self.low_run + 1 if low else 0
        if self.low_run < self.window:
            self.collapsed_at = NOT_COLLAPSED
        elif self.collapsed_at == NOT_COLLAPSED:
            self.collapsed_at = iteration
        return {
            "critic_collapsed": int(self.collapsed_at != NOT_COLLAPSED),
            "critic_collapsed_at": self.collapsed_at,
        }

    def replay(self, history: list[tuple[int, float]]) -> None:
        """Rebuild the state from (iteration, explained variance) pairs before a restore."""
        for iteration, value in history:
            self.update(iteration, value)
