"""Exact statistics of the closed-loop tables: Clopper-Pearson intervals for a success
rate and two-sided Fisher exact tests between two policies (scipy)."""

from __future__ import annotations

from scipy import stats


def clopper_pearson(successes: int, trials: int, alpha: float = 0.05) -> tuple[float, float]:
    """Exact (1 - alpha) interval for a binomial rate, as fractions."""
    if not 0 <= successes <= trials or trials == 0:
        raise ValueError(f"need 0 <= successes <= trials and trials > 0, got {successes}/{trials}")
    lo = 0.0 if successes == 0 else float(stats.beta.ppf(alpha / 2, successes, trials - successes + 1))
    hi = 1.0 if successes == trials else float(stats.beta.ppf(1 - alpha / 2, successes + 1, trials - successes))
    return lo, hi


def fisher_exact(a_success: int, a_trials: int, b_success: int, b_trials: int) -> float:
    """Two-sided p of the 2x2 table (successes, failures) x (policy A, policy B)."""
    table = [[a_success, a_trials - a_success], [b_success, b_trials - b_success]]
    return float(stats.fisher_exact(table, alternative="two-sided").pvalue)


def rate_cell(successes: int, trials: int) -> str:
    """'100 [69.2, 100]': percent with the exact 95% interval, like the paper's tables."""
    lo, hi = clopper_pearson(successes, trials)
    return f"{100 * successes / trials:.3g} [{100 * lo:.3g}, {100 * hi:.3g}]"
