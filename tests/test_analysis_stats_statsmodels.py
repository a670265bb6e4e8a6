"""The Wilson interval and the exact McNemar test, computed on scipy alone, are statsmodels' results
bit for bit (statsmodels is the reference; the analysis does not import it)."""

import pytest
from statsmodels.stats.contingency_tables import mcnemar
from statsmodels.stats.proportion import proportion_confint

from geocond.analysis.stats import mcnemar_p, wilson_pct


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
