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


# ---------------------------------------------------------------- the seed as the unit
# The McNemar test above treats a contrast's pairs as independent. They are not: every episode of a
# (condition, seed) comes from one training run, so a good or bad seed moves all its episodes at
# once. With the seed as the unit, a contrast is S per-seed differences (the pairs of runs that share
# a seed, over the same (task, episode) keys). Under "no condition effect" the two runs of a seed are
# exchangeable, so each per-seed difference is as likely positive as negative: the exact sign-flip
# randomization test needs nothing else (no normality, no independence within a seed). A mixed
# model's Wald test would assume the normal limit, which three to six seeds are far from.
MAX_EXACT_SEEDS = 20  # 2**20 sign assignments: exact enumeration stays under a second


def sign_flip_p(differences) -> float:
    """Exact two-sided p of the sign-flip randomization test of mean(differences) = 0: the share of
    all 2**S sign assignments whose |mean| is at least the observed one."""
    import numpy as np

    d = np.asarray(differences, dtype=float)
    if d.size == 0 or not np.any(d):
        return 1.0
    if d.size > MAX_EXACT_SEEDS:
        raise ValueError(f"sign_flip_p: {d.size} units; exact enumeration is limited to {MAX_EXACT_SEEDS}")
    signs = 1 - 2 * ((np.arange(2**d.size)[:, None] >> np.arange(d.size)[None, :]) & 1)
    means = np.abs(signs @ d) / d.size
    observed = abs(d.sum()) / d.size
    # a relative tolerance: sums of the same numbers in another order may differ in the last bits
    return float(np.mean(means >= observed * (1 - 1e-12)))


def t_interval(differences, confidence: float = 0.95) -> list[float] | None:
    """Student t interval of the mean of ``differences`` (df S - 1); None for fewer than 2."""
    import numpy as np
    from scipy.stats import t

    d = np.asarray(differences, dtype=float)
    if d.size < 2:
        return None
    half = t.ppf(0.5 + confidence / 2, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size)
    return [float(d.mean() - half), float(d.mean() + half)]


def seed_level_test(a: Mapping[PairKey, bool], b: Mapping[PairKey, bool], keys, confidence: float = 0.95) -> dict:
    """The contrast a - b with the training seed as the unit (see above): ``per_seed_pp`` (a's rate
    minus b's over the seed's keys), their ``mean_pp`` and ``sd_pp``, the exact sign-flip ``p``,
    ``min_attainable_p`` (2 / 2**S: three seeds can never give less than 0.25), the t ``interval_pp``
    at ``confidence`` and ``within_seed_var_pp2``, the binomial part of a per-seed difference's
    variance (the share of discordant pairs minus the squared difference, over the pairs a seed has),
    so that ``between_seed_sd_pp`` is what the seeds add beyond it (0 where the spread is all
    binomial)."""
    import numpy as np

    by_seed: dict[int, list] = {}
    for k in keys:
        by_seed.setdefault(k[0], []).append(k)
    seeds = sorted(by_seed)
    per_seed, within = {}, []
    for s in seeds:
        ks = by_seed[s]
        wins, losses = paired_counts(a, b, ks)
        per_seed[s] = diff_pp(a, b, ks)
        share = (wins + losses) / len(ks)
        within.append((share - ((wins - losses) / len(ks)) ** 2) / len(ks) * 1e4)
    d = np.array(list(per_seed.values()))
    sd = float(d.std(ddof=1)) if d.size > 1 else None
    within_var = float(np.mean(within)) if within else None
    between = None if sd is None else float(np.sqrt(max(sd**2 - within_var, 0.0)))
    return {
        "unit": "seed",
        "method": "exact sign-flip randomization of the per-seed differences; Student t interval",
        "n_seeds": len(seeds),
        "per_seed_pp": per_seed,
        "mean_pp": float(d.mean()) if d.size else None,
        "sd_pp": sd,
        "p": sign_flip_p(d),
        "min_attainable_p": min(1.0, 2.0 / 2 ** len(seeds)) if seeds else None,
        "confidence": confidence,
        "interval_pp": t_interval(d, confidence),
        "within_seed_var_pp2": within_var,
        "between_seed_sd_pp": between,
    }


def seed_level_power(n_seeds: int, pairs_per_seed: int, diff_pp: float, between_seed_sd_pp: float,
                     discordant_rate: float, alpha: float = ALPHA) -> float:
    """Power of a two-sided t test on ``n_seeds`` per-seed differences (the sign-flip test's large-S
    twin) to detect a true ``diff_pp``, when the runs' seeds add ``between_seed_sd_pp`` of spread and
    each seed contributes ``pairs_per_seed`` pairs at ``discordant_rate`` (noncentral t, exact)."""
    import numpy as np
    from scipy.stats import nct, t

    if n_seeds < 2:
        return 0.0
    delta = diff_pp / 100.0
    var_seed = (between_seed_sd_pp / 100.0) ** 2 + max(discordant_rate - delta**2, 0.0) / pairs_per_seed
    if var_seed <= 0:
        return 1.0
    ncp = delta / np.sqrt(var_seed / n_seeds)
    crit = t.ppf(1 - alpha / 2, n_seeds - 1)
    return float(nct.sf(crit, n_seeds - 1, ncp) + nct.cdf(-crit, n_seeds - 1, ncp))
