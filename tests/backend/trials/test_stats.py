"""Table 3 against independent oracles: numpy for the means, scipy's ttest_rel and the
t distribution (from the textbook formula) for the paired test."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats as scipy_stats

from backend.trials import STEPS, Trial, format_table3, table3
from backend.trials.stats import ROWS, select_pairs

from .conftest import PAPER_MEANS, PAPER_REDUCTION_PCT, T0, paper_like_trials

MEAN_TOL_S = 1e-9
P_REL_TOL = 1e-9
PAPER_ROUNDING_PCT = 0.05  # the paper's reductions come from unrounded means


def complete(operator: str, set_index: int, mode: str, *steps: float, at: float = T0) -> Trial:
    return Trial(operator, set_index, mode, "import", at, "complete", *steps)


def step_times(trials: list[Trial], mode: str, step: str) -> np.ndarray:
    """The oracle's own pairing: sort by (operator, set), one trial per pair and mode."""
    chosen = sorted((t for t in trials if t.mode == mode), key=lambda t: (t.operator, t.set_index))
    if step == "total":
        return np.array([sum(t.durations().values()) for t in chosen])
    return np.array([t.durations()[step] for t in chosen])


def test_paper_like_data_against_numpy_and_scipy():
    trials = paper_like_trials()
    table = table3(trials)
    assert table.n_pairs == 12 and table.note is None
    for step in ROWS:
        conventional = step_times(trials, "conventional", step)
        assisted = step_times(trials, "assisted", step)
        row = table.row(step)
        assert row.n_pairs == 12
        assert row.mean_conventional_s == pytest.approx(np.mean(conventional), abs=MEAN_TOL_S)
        assert row.mean_assisted_s == pytest.approx(np.mean(assisted), abs=MEAN_TOL_S)
        reduction = 100 * (1 - np.mean(assisted) / np.mean(conventional))
        assert row.reduction_pct == pytest.approx(reduction, rel=1e-12)
        expected = scipy_stats.ttest_rel(conventional, assisted)
        assert row.p == pytest.approx(expected.pvalue, rel=P_REL_TOL)
        assert row.t == pytest.approx(expected.statistic, rel=P_REL_TOL)
        # and from first principles: t = mean(d) / (sd(d) / sqrt(n)), two-sided, n - 1 dof
        d = conventional - assisted
        t = d.mean() / (d.std(ddof=1) / math.sqrt(len(d)))
        assert row.t == pytest.approx(t, rel=1e-9)
        assert row.p == pytest.approx(2 * scipy_stats.t.sf(abs(t), len(d) - 1), rel=1e-9)
        assert row.significant == (row.p < 0.05)


def test_the_paper_means_give_the_paper_reductions():
    table = table3(paper_like_trials())
    for step in STEPS:
        assert table.row(step).mean_conventional_s == pytest.approx(
            PAPER_MEANS["conventional"][step], abs=1e-9
        )
    for step, reduction in PAPER_REDUCTION_PCT.items():
        assert table.row(step).reduction_pct == pytest.approx(reduction, abs=PAPER_ROUNDING_PCT)
    assert table.row("total").mean_conventional_s == pytest.approx(130.92, abs=1e-9)


def test_a_small_known_case():
    # d = [2, 1, 3]: mean 2, sd 1, t = 2 sqrt(3), 2 degrees of freedom
    trials = [
        complete("A", 1, "conventional", 10.0, 5.0, 20.0),
        complete("A", 1, "assisted", 8.0, 5.0, 20.0),
        complete("A", 2, "conventional", 12.0, 5.0, 20.0),
        complete("A", 2, "assisted", 11.0, 5.0, 20.0),
        complete("B", 1, "conventional", 14.0, 5.0, 20.0),
        complete("B", 1, "assisted", 11.0, 5.0, 20.0),
    ]
    row = table3(trials).row("approaching")
    assert row.t == pytest.approx(2 * math.sqrt(3))
    assert row.p == pytest.approx(0.0741799, abs=1e-6)
    assert row.mean_conventional_s == pytest.approx(12.0)
    assert row.mean_assisted_s == pytest.approx(10.0)
    assert row.reduction_pct == pytest.approx(100 / 6)
    assert row.significant is False
    # seizing is the same in both modes for every pair: no test, said so
    seizing = table3(trials).row("seizing")
    assert seizing.p is None and "undefined" in seizing.note
    assert seizing.reduction_pct == 0.0


def test_only_pairs_complete_in_both_modes_count():
    trials = paper_like_trials(operators=("A",), sets=3)
    extra = [
        complete("A", 4, "conventional", 1.0, 1.0, 1.0),  # no assisted partner
        complete("A", 5, "conventional", 1.0, 1.0, 1.0),
        Trial("A", 5, "assisted", "page", T0, "aborted", 1.0),  # partner aborted
        Trial("A", 6, "conventional", "page", T0, "running", 2.0),
        complete("A", 6, "assisted", 1.0, 1.0, 1.0),  # partner still running
    ]
    table = table3(trials + extra)
    assert table.n_pairs == 3 and table.pairs == (("A", 1), ("A", 2), ("A", 3))
    assert table.unpaired == 3 and table.superseded == 0
    base = table3(trials)
    assert table.rows == base.rows


def test_a_rerun_supersedes_the_earlier_trial_of_its_pair_and_mode():
    trials = paper_like_trials(operators=("A",), sets=2)
    first = next(t for t in trials if t.mode == "assisted" and t.set_index == 1)
    rerun = replace(first, started_at=first.started_at + 10_000.0, approaching_s=1.0, id=99)
    pairs, unpaired, superseded = select_pairs([*trials, rerun])
    assert superseded == 1 and unpaired == 0
    assert rerun in [a for _, a in pairs] and first not in [a for _, a in pairs]


@pytest.mark.parametrize("n_pairs", [0, 1])
def test_fewer_than_two_pairs_give_no_p_and_say_so(n_pairs):
    trials = paper_like_trials(operators=("A",), sets=max(n_pairs, 1))[: 2 * n_pairs]
    trials.append(complete("B", 1, "conventional", 1.0, 1.0, 1.0))
    table = table3(trials)
    assert table.n_pairs == n_pairs
    assert all(row.p is None and row.t is None for row in table.rows)
    assert "at least 2" in table.note and f"{n_pairs}" in table.note
    if n_pairs == 0:
        assert table.row("total").mean_conventional_s is None
    else:
        assert table.row("total").mean_conventional_s == pytest.approx(trials[0].total_s)
    assert "p is not given" in format_table3(table)


def test_the_text_has_the_papers_layout():
    text = format_table3(table3(paper_like_trials()))
    lines = text.splitlines()
    assert "12 (operator, set) pairs" in lines[0] and "alpha = 0.05" in lines[0]
    assert lines[2].split() == ["step", "conventional", "assisted", "reduction", "p"]
    body = {line.split()[0]: line.split() for line in lines[3:7]}
    assert list(body) == list(ROWS)
    assert body["total"][1] == "130.92"
    assert body["seizing"][2] == "10.46"
    assert "* p < 0.05" in text


def test_to_dict_is_plain_json():
    import json

    data = json.loads(json.dumps(table3(paper_like_trials()).to_dict()))
    assert data["n_pairs"] == 12
    assert [row["step"] for row in data["rows"]] == list(ROWS)
    assert data["pairs"][0] == {"operator": "A", "set_index": 1}
