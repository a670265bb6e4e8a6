"""The statistics of geocond.analysis.stats.

The smallest paired difference a contrast's episodes can detect (exact McNemar power).

The Wilson interval and the exact McNemar test, computed on scipy alone, are statsmodels' results
bit for bit (statsmodels is the reference; the analysis does not import it).

The seed-level test (geocond.analysis.stats.seed_level_test) against simulated studies whose
training seeds have a known variance: its false-positive rate at the nominal level, where McNemar's
over pairs is far above it, and its power."""

from __future__ import annotations

import numpy as np
import pytest
from statsmodels.stats.contingency_tables import mcnemar
from statsmodels.stats.proportion import proportion_confint

from geocond.analysis import stats
from geocond.analysis.stats import detectable_difference_pp, mcnemar_p, mcnemar_power, wilson_pct


@pytest.mark.parametrize("n_pairs, p_win, p_loss", [(90, 0.2, 0.05), (90, 0.12, 0.12), (18, 0.4, 0.05)])
def test_mcnemar_power_is_the_rejection_rate_of_simulated_paired_episodes(n_pairs, p_win, p_loss):
    u = np.random.default_rng(0).random((4000, n_pairs))
    wins, losses = (u < p_win).sum(axis=1), ((u >= p_win) & (u < p_win + p_loss)).sum(axis=1)
    simulated = np.mean([mcnemar_p(int(w), int(l)) <= 0.05 for w, l in zip(wins, losses)])
    assert mcnemar_power(n_pairs, p_win, p_loss) == pytest.approx(simulated, abs=0.025)


def test_detectable_difference_is_the_smallest_with_80_percent_power():
    n, discordant = 90, 0.3
    diff = detectable_difference_pp(n, discordant) / 100
    assert mcnemar_power(n, (discordant + diff) / 2, (discordant - diff) / 2) >= 0.8
    smaller = diff - 0.005
    assert mcnemar_power(n, (discordant + smaller) / 2, (discordant - smaller) / 2) < 0.8


def test_more_pairs_detect_smaller_differences_and_rare_discordance_detects_none():
    assert detectable_difference_pp(540, 0.3) < detectable_difference_pp(90, 0.3) < detectable_difference_pp(18, 0.5)
    assert detectable_difference_pp(90, 0.02) is None  # two discordant pairs expected: never significant
    assert detectable_difference_pp(90, 0.0) is None


@pytest.mark.parametrize("n", [1, 2, 3, 7, 10, 30, 90, 97, 150, 270, 1000])
def test_wilson_interval_is_statsmodels_wilson_bit_for_bit(n):
    for k in range(n + 1):
        lo, hi = proportion_confint(k, n, alpha=0.05, method="wilson")
        assert wilson_pct(k, n) == [float(lo) * 100.0, float(hi) * 100.0], (k, n)


def test_exact_mcnemar_p_is_statsmodels_exact_mcnemar_bit_for_bit():
    for wins in range(41):
        for losses in range(41):
            if wins + losses == 0:
                continue
            expected = float(mcnemar([[0, wins], [losses, 0]], exact=True).pvalue)
            assert mcnemar_p(wins, losses) == expected, (wins, losses)


TASKS = (0, 4, 8)


def simulated_contrast(rng, n_seeds, states, seed_sd_logit, effect_logit, base_logit=0.0):
    """Two conditions' successes over (seed, task, episode) keys: a run (condition, seed) draws one
    logit offset with sd ``seed_sd_logit`` that moves all of its episodes; ``effect_logit`` is a's."""
    a, b = {}, {}
    for s in range(n_seeds):
        run_a, run_b = rng.normal(0.0, seed_sd_logit, size=2)
        for t in TASKS:
            for e in range(states):
                key = (s, t, e)
                a[key] = rng.random() < 1 / (1 + np.exp(-(base_logit + run_a + effect_logit)))
                b[key] = rng.random() < 1 / (1 + np.exp(-(base_logit + run_b)))
    return a, b


def rejection_rates(n_studies, **design):
    rng = np.random.default_rng(20261223)
    seed_level = mcnemar = 0
    for _ in range(n_studies):
        a, b = simulated_contrast(rng, **design)
        keys = sorted(a)
        seed_level += stats.seed_level_test(a, b, keys)["p"] <= stats.ALPHA
        mcnemar += stats.paired_test(a, b, keys)["p"] <= stats.ALPHA
    return seed_level / n_studies, mcnemar / n_studies


@pytest.mark.parametrize("seed_sd_logit", [0.0, 1.0])
def test_seed_level_test_keeps_its_false_positive_rate_at_the_nominal_level(seed_sd_logit):
    n = 400
    rate, _ = rejection_rates(n, n_seeds=6, states=15, seed_sd_logit=seed_sd_logit, effect_logit=0.0)
    margin = 3 * np.sqrt(stats.ALPHA * (1 - stats.ALPHA) / n)
    assert rate <= stats.ALPHA + margin


def test_mcnemar_over_pairs_rejects_far_too_often_when_seeds_vary_and_the_seed_level_test_does_not():
    seed_level, mcnemar = rejection_rates(300, n_seeds=6, states=15, seed_sd_logit=1.0, effect_logit=0.0)
    assert mcnemar > 3 * stats.ALPHA
    assert seed_level < mcnemar / 3


def test_seed_level_test_detects_a_large_effect_with_eight_seeds_as_often_as_its_power_says():
    n = 300
    design = dict(n_seeds=8, states=15, seed_sd_logit=0.3, effect_logit=1.2)
    rate, _ = rejection_rates(n, **design)
    # the predicted power at the design's expected difference, spread and discordance
    p_a, p_b = 1 / (1 + np.exp(-1.2)), 0.5
    discordant = p_a * (1 - p_b) + p_b * (1 - p_a)
    predicted = stats.seed_level_power(8, 3 * 15, (p_a - p_b) * 100, 0.3 * 0.25 * np.sqrt(2) * 100, discordant)
    assert rate >= 0.8
    assert abs(rate - predicted) < 0.1


def test_sign_flip_p_is_the_share_of_sign_assignments_at_least_as_extreme():
    # every assignment of signs to (1, 2, 3), enumerated by hand
    d = [1.0, 2.0, 3.0]
    means = [abs(sa * 1 + sb * 2 + sc * 3) / 3 for sa in (1, -1) for sb in (1, -1) for sc in (1, -1)]
    assert stats.sign_flip_p(d) == sum(m >= 2.0 for m in means) / 8
    assert stats.sign_flip_p([0.0, 0.0]) == 1.0
    assert stats.sign_flip_p([5.0] * 5) == 2 / 2**5


def test_seed_level_interval_is_the_t_interval_of_the_per_seed_differences():
    from scipy.stats import t

    a = {(s, 0, e): e < s + 1 for s in range(4) for e in range(4)}
    b = {(s, 0, e): e < 1 for s in range(4) for e in range(4)}
    out = stats.seed_level_test(a, b, sorted(a))
    d = np.array([0.0, 25.0, 50.0, 75.0])
    assert out["per_seed_pp"] == dict(enumerate(d))
    half = t.ppf(0.975, 3) * d.std(ddof=1) / 2
    assert out["interval_pp"] == pytest.approx([d.mean() - half, d.mean() + half])
    assert out["min_attainable_p"] == 2 / 16
