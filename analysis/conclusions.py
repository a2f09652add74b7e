"""The thesis's four conclusions, each tested at two levels (analysis/statistics.py).

- **Seed 0, the thesis's protocol:** two rows' rates on the same test episodes (100 per
  terrain, terrain seeds 1000-1099), Boschloo's exact test.
- **Over the training seeds** each row has: the probability of improvement with its
  bootstrap interval, and an exact permutation test of the difference of the means.

A comparison holds where its test is significant at 5 % in the claimed direction, does not
hold where it is significant the other way, and otherwise cannot be told. A conclusion of
several comparisons holds where every one of them holds and does not hold where one of
them does not. "A target of v* = 5 m/s fails" is a claim of no success: it holds while
exp3's successes cannot be told from none (Boschloo against 0 of as many episodes), and
does not hold where they can.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from analysis import statistics, tables
from envs.terrain import TERRAIN_KINDS

Rows = dict[str, dict]  # seed 0's measured values per row: tables.measured_row(...).values
HOLDS, FAILS, UNTOLD = "holds", "does not hold", "cannot be told with these seeds"


@dataclass(frozen=True)
class Comparison:
    """The claim that `better` has a higher success rate (a lower falling rate) than
    `other`; `other` None: that `better` has no success at all."""

    better: str
    other: str | None
    rate: str  # one of tables.RATE_COLUMNS

    @property
    def lower_is_better(self) -> bool:
        return self.rate.endswith("_falling")

    @property
    def rows(self) -> tuple[str, ...]:
        return (self.better,) if self.other is None else (self.better, self.other)

    def __str__(self) -> str:
        words = self.rate.replace("_", " ")
        if self.other is None:
            return f"{self.better}: no {words}"
        return f"{self.better} {'<' if self.lower_is_better else '>'} {self.other}: {words}"


@dataclass(frozen=True)
class Conclusion:
    title: str
    comparisons: tuple[Comparison, ...]
    reports_ratio: bool = False  # how many times as often the other row falls

    def thesis(self) -> str:
        """The thesis's numbers behind it (table 4.3, analysis/thesis_tables.csv), of the
        rows the thesis has."""
        paper = tables.paper_table("4.3")
        parts = []
        for row in dict.fromkeys(name for c in self.comparisons for name in c.rows if name in paper.index):
            kinds = dict.fromkeys(c.rate.split("_")[1] for c in self.comparisons if row in c.rows)
            rates = [
                f"{kind} " + " / ".join(f"{100 * paper.loc[row, f'{t}_{kind}']:.0f} %" for t in TERRAIN_KINDS)
                for kind in kinds
            ]
            parts.append(f"{row} {', '.join(rates)}")
        return "thesis (rough / flat): " + "; ".join(parts)


def _on_both_terrains(better: str, others: tuple[str | None, ...], rate: str) -> tuple[Comparison, ...]:
    return tuple(Comparison(better, other, f"{t}_{rate}") for other in others for t in TERRAIN_KINDS)


CONCLUSIONS = (
    Conclusion(
        "DRS (exp6) has the best success rate and the lowest falling rate",
        _on_both_terrains("exp6", ("exp1", "exp2", "exp4", "exp5"), "success")
        + _on_both_terrains("exp6", ("exp2", "exp4", "exp5"), "falling"),
    ),
    Conclusion(
        "A target of v* = 5 m/s (exp3) fails",
        _on_both_terrains("exp3", (None,), "success"),
    ),
    Conclusion(
        "The new LIDAR (exp4) helps against the old (exp2)",
        _on_both_terrains("exp4", ("exp2",), "success"),
    ),
    Conclusion(
        "DRS cuts the falling rate of exp5 by about 3.5x",
        _on_both_terrains("exp6", ("exp5",), "falling"),
        reports_ratio=True,
    ),
)


# Beyond the thesis: the hyperparameters the PBT sweeps found (experiments/thesis.yaml's
# pbt_best, pbt_refine_best and pbt_refine_replay, issue 30) against appendix A's, trained
# with the same seeds.
PBT_ROWS = {
    "pbt_best": "The first PBT sweep's best hyperparameters (pbt_best)",
    "pbt_refine_best": "The refinement sweep's best hyperparameters (pbt_refine_best)",
    "pbt_refine_replay": "Runs with the refinement sweep's best schedule replayed (pbt_refine_replay)",
}
BEYOND_THE_THESIS = tuple(
    Conclusion(f"{words} {claim} than appendix A's (exp6)", _on_both_terrains(row, ("exp6",), rate))
    for row, words in PBT_ROWS.items()
    for claim, rate in (("succeed more often", "success"), ("fall less often", "falling"))
)


def rows_of(tested: tuple[Conclusion, ...]) -> tuple[str, ...]:
    """The rows the conclusions compare, in the order they first name them."""
    return tuple(dict.fromkeys(name for c in tested for compared in c.comparisons for name in compared.rows))


@dataclass(frozen=True)
class Outcome:
    """One comparison tested at one level: the verdict and the line that shows why."""

    verdict: str
    text: str


def _percent(value: float) -> str:
    return f"{100 * value:.0f} %"


def _count(values: dict, rate: str) -> tuple[int, int]:
    episodes = int(values[f"{rate.split('_')[0]}_episodes"])
    return round(values[rate] * episodes), episodes


def on_seed_0(comparison: Comparison, rows: Rows) -> Outcome | None:
    """Boschloo's test on the two rows' seed-0 episodes; None where a row is missing."""
    if any(name not in rows or rows[name].get(comparison.rate) is None for name in comparison.rows):
        return None
    count, episodes = _count(rows[comparison.better], comparison.rate)
    if comparison.other is None:
        p_value = statistics.boschloo(count, episodes, 0, episodes)
        verdict = HOLDS if p_value >= statistics.LEVEL else FAILS
        return Outcome(verdict, f"{count} of {episodes}, p = {p_value:.2g} against none")
    other_count, other_episodes = _count(rows[comparison.other], comparison.rate)
    p_value = statistics.boschloo(count, episodes, other_count, other_episodes)
    as_claimed = (count / episodes < other_count / other_episodes) == comparison.lower_is_better
    rates = f"{_percent(count / episodes)} against {_percent(other_count / other_episodes)}"
    return Outcome(
        statistics.verdict(p_value, as_claimed and count != other_count), f"{rates}, p = {p_value:.2g}"
    )


def _seed_values(per_seed: pd.DataFrame, row: str, column: str) -> np.ndarray:
    return per_seed.loc[per_seed["Exp."] == row, column].dropna().to_numpy(dtype=float)


def _listed(values: np.ndarray) -> str:
    return f"{_percent(values.mean())} [{', '.join(f'{100 * v:.0f}' for v in values)}]"


def over_seeds(comparison: Comparison, per_seed: pd.DataFrame) -> Outcome | None:
    """The probability of improvement and the permutation test over each row's seeds
    (`seeds.per_seed`); for the no-success claim, Boschloo against none for every seed.
    None where a row has no evaluated seed."""
    better = _seed_values(per_seed, comparison.better, comparison.rate)
    if comparison.other is None:
        if len(better) == 0:
            return None
        episodes = _seed_values(per_seed, comparison.better, f"{comparison.rate.split('_')[0]}_episodes")
        p_values = [
            statistics.boschloo(round(rate * n), int(n), 0, int(n)) for rate, n in zip(better, episodes)
        ]
        verdict = HOLDS if min(p_values) >= statistics.LEVEL else FAILS
        return Outcome(verdict, f"{_listed(better)}, smallest p = {min(p_values):.2g} against none")
    other = _seed_values(per_seed, comparison.other, comparison.rate)
    if len(better) == 0 or len(other) == 0:
        return None
    sign = -1.0 if comparison.lower_is_better else 1.0  # improvement: a lower falling rate
    improvement = statistics.probability_of_improvement(sign * better, sign * other)
    low, high = statistics.probability_of_improvement_interval(sign * better, sign * other)
    p_value = statistics.permutation_test(better, other)
    as_claimed = sign * (better.mean() - other.mean()) > 0
    best_possible = statistics.smallest_permutation_p(len(better), len(other))
    return Outcome(
        statistics.verdict(p_value, as_claimed),
        f"{_listed(better)} against {_listed(other)}, P(improvement) {improvement:.2f} "
        f"({low:.2f}-{high:.2f}), p = {p_value:.2g} (at best {best_possible:.2g} with "
        f"{len(better)} + {len(other)} seeds)",
    )


def combined(verdicts: list[str]) -> str:
    """A conclusion's verdict from its comparisons'."""
    if FAILS in verdicts:
        return FAILS
    return HOLDS if verdicts and all(v == HOLDS for v in verdicts) else UNTOLD


def _falling_ratio(conclusion: Conclusion, rows: Rows, per_seed: pd.DataFrame) -> str:
    """For the 3.5x claim: how many times as often exp5 falls as exp6, per terrain."""
    parts = []
    for comparison in conclusion.comparisons:
        seed_0 = [rows.get(name, {}).get(comparison.rate) for name in (comparison.other, comparison.better)]
        means = [
            _seed_values(per_seed, name, comparison.rate) for name in (comparison.other, comparison.better)
        ]
        ratios = []
        for label, (worse, better) in (
            ("seed 0", seed_0),
            ("over the seeds' means", [m.mean() if len(m) else None for m in means]),
        ):
            if worse is not None and better is not None:
                ratios.append(
                    f"{label} {worse / better:.1f}x" if better > 0 else f"{label}: no falls in exp6"
                )
        if ratios:
            parts.append(f"{comparison.rate.split('_')[0]}: {', '.join(ratios)}")
    return f" How many times as often exp5 falls as exp6: {'; '.join(parts)}." if parts else ""


HOW_THEY_ARE_TESTED = (
    "Each conclusion is tested at two levels. **Seed 0** is the thesis's protocol: one trained "
    "policy per row, compared on the same test episodes with Boschloo's exact test. **Over the seeds** "
    "compares the rows' training seeds: the probability that a seed of the first row beats one of the "
    "second (P(improvement), 95 % bootstrap interval) and an exact permutation test of the means, "
    "which with three seeds a side cannot go below p = 0.1: such a comparison cannot be told at the "
    "5 % level whatever the rates. A comparison holds or does not hold where p < 0.05 in the claimed "
    "or the other direction; a conclusion holds where all its comparisons hold."
)


def report(rows: Rows, per_seed: pd.DataFrame, tested: tuple[Conclusion, ...] = CONCLUSIONS) -> list[str]:
    """RESULTS.md's lines for the conclusions `tested` (HOW_THEY_ARE_TESTED says how): per
    conclusion its verdict at both levels and a table of its comparisons."""
    lines = []
    for conclusion in tested:
        tested = [(c, on_seed_0(c, rows), over_seeds(c, per_seed)) for c in conclusion.comparisons]
        missing = sorted(
            {name for c, seed_0, _ in tested if seed_0 is None for name in c.rows if name not in rows}
        )
        levels = []
        for label, index in (("seed 0", 1), ("over the seeds", 2)):
            outcomes = [entry[index] for entry in tested]
            if all(outcome is None for outcome in outcomes):
                continue
            verdict = combined([o.verdict for o in outcomes if o is not None])
            partial = verdict != FAILS and any(o is None for o in outcomes)
            levels.append(f"{label}: **{'not checked in full' if partial else verdict}**")
        summary = "; ".join(levels) or "not checked yet"
        lines.append(f"**{conclusion.title}.** {summary[0].upper()}{summary[1:]}.")
        if missing:
            lines[-1] += f" Not evaluated yet: {', '.join(missing)}."
        ratio = _falling_ratio(conclusion, rows, per_seed) if conclusion.reports_ratio else ""
        thesis = conclusion.thesis()
        lines[-1] += f"{ratio} ({thesis}.)" if thesis.partition(": ")[2] else ratio
        present = [(c, s, o) for c, s, o in tested if s is not None or o is not None]
        if present:
            lines += [
                "",
                "| comparison | seed 0 | seed 0: verdict | over the seeds | over the seeds: verdict |",
                "|---|---|---|---|---|",
            ]
            for comparison, seed_0, seeds in present:
                cells = [
                    str(comparison),
                    seed_0.text if seed_0 else "-",
                    seed_0.verdict if seed_0 else "-",
                    seeds.text if seeds else "-",
                    seeds.verdict if seeds else "-",
                ]
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return lines
