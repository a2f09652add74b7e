"""Tests for the thesis's conclusions, at the two levels where results differ.

- **Two rates on the same test episodes** (one trained policy each, 100 episodes on the
  same terrain seeds): Boschloo's exact test of two proportions (scipy), two-sided. Two
  Wilson intervals that overlap are not a test: 8/100 against 2/100 overlap, p = 0.056.
- **Two rows over training seeds** (one rate per seed): the probability of improvement,
  P(X > Y) + P(X = Y) / 2 over all pairs of one seed of each (the definition of Agarwal
  et al., "Deep RL at the edge of the statistical precipice", 2021, as rliable computes
  it per task), with a percentile bootstrap interval that resamples each row's seeds; and
  an exact permutation test of the difference of the means. With three seeds a side the
  permutation test cannot go below p = 0.1 (2 of the 20 ways to split six seeds): such a
  comparison "cannot be told with these seeds" at the 5 % level whatever the rates are.
"""

import itertools

import numpy as np
from scipy import stats

BOOTSTRAP_SEED = 0  # the resampling is itself seeded: the same intervals every time
LEVEL = 0.05


def boschloo(successes_a: int, trials_a: int, successes_b: int, trials_b: int) -> float:
    """Two-sided p-value of Boschloo's exact test that two proportions are equal."""
    for successes, trials in ((successes_a, trials_a), (successes_b, trials_b)):
        if trials < 1 or not 0 <= successes <= trials:
            raise ValueError(
                f"a proportion needs 0 <= successes <= trials, trials >= 1: {successes}/{trials}"
            )
    if successes_a + successes_b in (0, trials_a + trials_b):  # both none or both all: no difference
        return 1.0  # (scipy gives NaN: its statistic is undefined on such a table)
    table = [[successes_a, trials_a - successes_a], [successes_b, trials_b - successes_b]]
    return float(stats.boschloo_exact(table, alternative="two-sided").pvalue)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 for one seed of x against one seed of y, over all pairs."""
    x, y = np.asarray(x, dtype=float)[:, None], np.asarray(y, dtype=float)[None, :]
    if x.size == 0 or y.size == 0:
        raise ValueError("each side needs at least one seed")
    return float(np.mean((x > y) + 0.5 * (x == y)))


def probability_of_improvement_interval(
    x: np.ndarray, y: np.ndarray, resamples: int = 10_000, confidence: float = 0.95
) -> tuple[float, float]:
    """The percentile bootstrap interval of probability_of_improvement, each side's seeds
    resampled with replacement."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    draws_x = rng.integers(0, len(x), size=(resamples, len(x)))
    draws_y = rng.integers(0, len(y), size=(resamples, len(y)))
    estimates = [probability_of_improvement(x[dx], y[dy]) for dx, dy in zip(draws_x, draws_y)]
    tail = (1 - confidence) / 2
    return float(np.quantile(estimates, tail)), float(np.quantile(estimates, 1 - tail))


def permutation_test(x: np.ndarray, y: np.ndarray) -> float:
    """Two-sided exact p-value that x and y come from one distribution: the share of the
    ways to relabel the pooled seeds whose difference of means is at least as large."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    pooled = np.concatenate([x, y])
    observed = abs(x.mean() - y.mean())
    count = total = 0
    for chosen in itertools.combinations(range(len(pooled)), len(x)):
        mask = np.zeros(len(pooled), bool)
        mask[list(chosen)] = True
        total += 1
        count += abs(pooled[mask].mean() - pooled[~mask].mean()) >= observed - 1e-12
    return count / total


def smallest_permutation_p(seeds_x: int, seeds_y: int) -> float:
    """The smallest p-value permutation_test can give with these numbers of seeds."""
    ways = len(list(itertools.combinations(range(seeds_x + seeds_y), seeds_x)))
    return (2 if seeds_x == seeds_y else 1) / ways


def verdict(p_value: float, as_claimed: bool) -> str:
    """A conclusion's verdict from a test's p-value and whether the measured difference
    has the claimed direction: "holds", "does not hold" (significant the other way), or
    "cannot be told with these seeds" (not significant at LEVEL)."""
    if p_value >= LEVEL:
        return "cannot be told with these seeds"
    return "holds" if as_claimed else "does not hold"
