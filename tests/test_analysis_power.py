"""The smallest paired difference a contrast's episodes can detect (exact McNemar power)."""

import numpy as np
import pytest

from geocond.analysis.stats import detectable_difference_pp, mcnemar_p, mcnemar_power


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
