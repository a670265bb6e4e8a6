"""The descriptive statistics of Sec. 2 "Protocol": Wilson intervals, exact McNemar tests over
identical keys, per-seed / leave-one-seed-out / task-exclusion differences and cell signs.

Rates and differences are in percent / percentage points; nothing is rounded here.
scipy is imported on first use, so importing this module stays cheap. The Wilson interval and the
exact McNemar test are statsmodels' (``proportion_confint(method="wilson")``, ``mcnemar(exact=True)``)
term for term on scipy alone: importing statsmodels would cost every analysis job about 0.2 s
more (its package imports its tools and their dependencies); the tests check both against
statsmodels bit for bit.
"""

from __future__ import annotations

import functools
from typing import Hashable, Mapping

PairKey = tuple[int, int, int]  # (seed, task, episode)
ALPHA = 0.05  # the level the detectable difference is computed at (two-sided)
POWER = 0.8


def wilson_pct(successes: int, n: int) -> list[float]:
    """Wilson 95% interval of successes/n, in percent."""
    import numpy as np
    from scipy.stats import norm

    # statsmodels' arithmetic, in its order, so the floats are the same bits
    count, nobs = np.asarray(successes), np.asarray(n)
    q = count / nobs
    crit = norm.isf(0.05 / 2.0)
    crit2 = crit**2
    denom = 1 + crit2 / nobs
    center = (q + crit2 / (2 * nobs)) / denom
    dist = crit * np.sqrt(q * (1.0 - q) / nobs + crit2 / (4.0 * nobs**2))
    dist /= denom
    lo, hi = np.clip(center - dist, 0, 1), np.clip(center + dist, 0, 1)
    return [float(lo) * 100.0, float(hi) * 100.0]


def mcnemar_p(wins: int, losses: int) -> float:
    """Exact two-sided McNemar p from the discordant counts (1.0 when there are none)."""
    if wins + losses == 0:
        return 1.0
    return float(_exact_mcnemar_p(float(min(wins, losses)), int(wins + losses)))


def _exact_mcnemar_p(smaller, discordant):
    """The exact two-sided McNemar p from the smaller discordant count and their total (numbers or
    numpy arrays). Concordant cells do not enter the exact test. As statsmodels: twice the smaller
    tail of Binomial(discordant, 1/2), at most 1."""
    import numpy as np
    from scipy.stats import binom

    return np.minimum(binom.cdf(smaller, discordant, 0.5) * 2, 1.0)


@functools.lru_cache(maxsize=16)
def _mcnemar_rejects(n_pairs: int, alpha: float):
    """A boolean (d, w) array for d = 0..n_pairs discordant pairs and w = 0..n_pairs wins: True
    where w <= d and the exact test (:func:`mcnemar_p`'s) gives p <= alpha."""
    import numpy as np

    d, w = np.arange(n_pairs + 1)[:, None], np.arange(n_pairs + 1)[None, :]
    with np.errstate(invalid="ignore"):
        p = _exact_mcnemar_p(np.minimum(w, d - w), d)
    rejects = (w <= d) & (d > 0) & (p <= alpha)
    rejects.setflags(write=False)
    return rejects


def mcnemar_power(n_pairs: int, p_win: float, p_loss: float, alpha: float = ALPHA) -> float:
    """Probability that the exact McNemar test over ``n_pairs`` independent pairs rejects at
    ``alpha``, when a pair is a win with probability ``p_win`` and a loss with ``p_loss``: the
    discordant count d is Binomial(n, p_win + p_loss), the wins given d Binomial(d, p_win / (p_win +
    p_loss)), summed exactly over both."""
    import numpy as np
    from scipy.stats import binom

    discordant = p_win + p_loss
    if discordant <= 0:
        return 0.0
    d = np.arange(n_pairs + 1)
    wins_given_d = binom.pmf(d[None, :], d[:, None], p_win / discordant)  # rows d, columns w
    rejected_given_d = (wins_given_d * _mcnemar_rejects(n_pairs, alpha)).sum(axis=1)
    return float((binom.pmf(d, n_pairs, discordant) * rejected_given_d).sum())


def detectable_difference_pp(n_pairs: int, discordant_rate: float, alpha: float = ALPHA,
                             power: float = POWER) -> float | None:
    """The smallest paired difference (p_win - p_loss, percentage points) that the exact McNemar
    test over ``n_pairs`` detects with probability ``power`` at ``alpha``, holding the share of
    discordant pairs at ``discordant_rate`` (a contrast's observed (wins + losses) / n). None when
    even a one-sided discordance (every discordant pair a win) is not detected that often."""
    if n_pairs <= 0 or discordant_rate <= 0 or mcnemar_power(n_pairs, discordant_rate, 0.0, alpha) < power:
        return None
    lo, hi = 0.0, discordant_rate  # power rises with the difference at a fixed discordance
    for _ in range(40):
        mid = (lo + hi) / 2
        if mcnemar_power(n_pairs, (discordant_rate + mid) / 2, (discordant_rate - mid) / 2, alpha) >= power:
            hi = mid
        else:
            lo = mid
    return hi * 100.0


def sign_test_p(wins: int, losses: int) -> float:
    """Exact two-sided sign test with ties dropped (1.0 when there are no non-ties)."""
    if wins + losses == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(wins, wins + losses, 0.5).pvalue)


def paired_counts(a: Mapping[Hashable, bool], b: Mapping[Hashable, bool], keys=None) -> tuple[int, int]:
    """(wins, losses) of a vs b over ``keys`` (default: a's keys): a succeeded and b failed / vice versa."""
    keys = a.keys() if keys is None else keys
    wins = sum(1 for k in keys if a[k] and not b[k])
    losses = sum(1 for k in keys if b[k] and not a[k])
    return wins, losses


def diff_pp(a: Mapping[Hashable, bool], b: Mapping[Hashable, bool], keys) -> float:
    """Success-rate difference a - b over ``keys`` (identical for both), in percentage points."""
    keys = list(keys)
    return (sum(map(bool, (a[k] for k in keys))) - sum(map(bool, (b[k] for k in keys)))) / len(keys) * 100.0


def paired_test(a: Mapping[PairKey, bool], b: Mapping[PairKey, bool], keys) -> dict:
    """{"wins", "losses", "p", "diff_pp"} of a vs b over ``keys``."""
    keys = list(keys)
    wins, losses = paired_counts(a, b, keys)
    return {"wins": wins, "losses": losses, "p": mcnemar_p(wins, losses), "diff_pp": diff_pp(a, b, keys)}


def _leave_one_out(keys, position: int, fn) -> dict:
    """``fn(keys without value v at position)`` for every value v there (sorted), where any keys remain."""
    out = {}
    for v in sorted({k[position] for k in keys}):
        rest = [k for k in keys if k[position] != v]
        if rest:
            out[v] = fn(rest)
    return out


def paired_test_without_seeds(a: Mapping[PairKey, bool], b: Mapping[PairKey, bool], keys, seeds) -> dict:
    """``paired_test`` over the keys whose seed is not in ``seeds`` (a failed run's seed left out
    of both conditions, Sec. 3.2), with ``paired_n``; the test fields are None when no key is left."""
    rest = [k for k in keys if k[0] not in set(seeds)]
    test = paired_test(a, b, rest) if rest else dict.fromkeys(("wins", "losses", "p", "diff_pp"))
    return {"seeds": sorted(seeds), "paired_n": len(rest), **test}


def contrast_stats(a: Mapping[PairKey, bool], b: Mapping[PairKey, bool]) -> dict:
    """Everything Table 3 and Sec. 3 report for one contrast, over the (identical) key set.

    Returns plain-keyed dicts (seed/task values as ints); the caller turns keys into strings.
    ``loso`` and ``without_task_pp`` leave out entries that would leave no keys (one seed / one task);
    ``loso_range_pp`` is then None.
    """
    keys = sorted(a)
    out = paired_test(a, b, keys)
    out["detectable_diff_pp"] = detectable_difference_pp(len(keys), (out["wins"] + out["losses"]) / len(keys))
    seeds = sorted({k[0] for k in keys})
    out["per_seed_pp"] = {s: diff_pp(a, b, [k for k in keys if k[0] == s]) for s in seeds}
    loso = _leave_one_out(keys, 0, lambda rest: paired_test(a, b, rest))
    out["loso"] = loso
    diffs = [v["diff_pp"] for v in loso.values()]
    out["loso_range_pp"] = [min(diffs), max(diffs)] if diffs else None
    out["without_task_pp"] = _leave_one_out(keys, 1, lambda rest: diff_pp(a, b, rest))
    out["cell_signs"] = cell_signs(a, b, keys)
    return out


def cell_signs(a: Mapping[PairKey, bool], b: Mapping[PairKey, bool], keys) -> dict:
    """Per (seed, task) cell, compare the success counts: wins / ties / losses and the sign-test p."""
    cells: dict[tuple[int, int], list[int]] = {}
    for k in keys:
        c = cells.setdefault((k[0], k[1]), [0, 0])
        c[0] += bool(a[k])
        c[1] += bool(b[k])
    wins = sum(1 for x, y in cells.values() if x > y)
    losses = sum(1 for x, y in cells.values() if x < y)
    ties = len(cells) - wins - losses
    return {"wins": wins, "ties": ties, "losses": losses, "p": sign_test_p(wins, losses)}
