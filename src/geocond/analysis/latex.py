"""The tables' cells and their rendering: number formats (U+2212 for minus, U+2013 for ranges)
and :class:`Table`, rendered as LaTeX (booktabs, ready to ``\\input``, escaped on rendering) and HTML."""

from __future__ import annotations

import html
import re
from dataclasses import dataclass, field

MINUS = "\u2212"
DASH = "\u2013"
DAGGER = "\u2020"
ARROW = "\u2192"
PLUS_MINUS = "\u00b1"
NONE = "---"
NOT_FINITE = "n/a"


# ---------------------------------------------------------------- number formatting
def format_number(x: float | None, digits: int = 1) -> str:
    """``x`` with ``digits`` decimals, U+2212 for minus and never "-0.0"; None as ---."""
    if x is None:  # e.g. a mean distance of episodes that all ended before their first observation
        return NONE
    s = f"{x:.{digits}f}"
    if s.startswith("-"):
        s = s[1:] if float(s) == 0 else MINUS + s[1:]  # no "-0.0"
    return s


def format_percent(x: float | None) -> str:
    """Percent with no decimals when integral (70), else one (27.8); None (no episode) as ---."""
    if x is None:
        return NONE
    return format_number(x, 0) if abs(x - round(x)) < 1e-9 else format_number(x, 1)


def format_p_value(p: float) -> str:
    """p at the paper's printed precision: 0.043, 0.541, 0.0075, 1.0."""
    if p >= 0.9995:
        return "1.0"
    if p >= 0.01:
        return f"{p:.3f}"
    if p >= 0.001:
        return f"{p:.2g}"
    mant, exp = f"{p:.1e}".split("e")
    return f"{mant}e{int(exp)}"


def format_wins_losses(wins: int, losses: int) -> str:
    """Discordant pairs as the paper prints them: "9–2"."""
    return f"{wins}{DASH}{losses}"


def format_rate(rate: float, ci: list[float]) -> str:
    """A rate in percent with its interval: "41.7 [24.5, 61.2]"."""
    return f"{format_number(rate)} [{format_number(ci[0])}, {format_number(ci[1])}]"


def format_l1(x: float | None) -> str:
    """A training L1 at App. B's precision (0.882); None (non-finite) as n/a."""
    return NOT_FINITE if x is None else format_number(x, 3)


def format_mean_sd(mean: float | None, sd: float | None) -> str:
    """Training L1s as "mean ± sd" (only the mean when there is no sd)."""
    if mean is None:
        return NOT_FINITE
    return format_l1(mean) if sd is None else f"{format_l1(mean)} {PLUS_MINUS} {format_l1(sd)}"


def format_seeds(seeds: list[int]) -> str:
    return ("seed " if len(seeds) == 1 else "seeds ") + ", ".join(map(str, seeds))


def format_count(c: dict) -> str:
    """A condition's successes over n with its rate, as Sec. 3.2 prints them: "10/60 (16.7%)"."""
    rate = "" if c["rate_pct"] is None else f" ({format_number(c['rate_pct'])}%)"
    return f"{c['successes']}/{c['n']}{rate}"


def format_excluded(ex: dict) -> str:
    """A contrast with failed seeds left out of both conditions:
    "excluding seed 0: b1 10/60 (16.7%), c0 15/60 (25.0%), 3-8, p=0.227"."""
    if not ex["paired_n"]:
        return f"excluding {format_seeds(ex['seeds'])}: no keys left"
    counts = "".join(f"{name} {format_count(c)}, " for name, c in ex["conditions"].items())
    return (f"excluding {format_seeds(ex['seeds'])}: {counts}{format_wins_losses(ex['wins'], ex['losses'])}, "
            f"p={format_p_value(ex['p'])}")


def format_parameters(n: int) -> str:
    """A parameter count with thousands separators: 6,215,224."""
    return f"{n:,}"


def format_trainable(c: dict) -> str:
    """A condition's trainable-parameter count (summary["conditions"]): its seeds' one count, their
    range where they differ, n/a without a training summary that gives it."""
    by_seed = c["trainable_parameters_by_seed"]
    if c["trainable_parameters"] is not None:
        return format_parameters(c["trainable_parameters"])
    if by_seed:
        return f"{format_parameters(min(by_seed.values()))}{DASH}{format_parameters(max(by_seed.values()))}"
    return NOT_FINITE


# ---------------------------------------------------------------- rendering
_TEX_ESCAPE = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
    MINUS: "$-$", DASH: "--", ARROW: r"$\to$", "\u2014": "---", DAGGER: r"$^\dagger$", PLUS_MINUS: r"$\pm$",
}


def tex_escape(text: str) -> str:
    out = "".join(_TEX_ESCAPE.get(ch, ch) for ch in text)
    # "1e-5"-style p-values -> $1\times10^{-5}$
    return re.sub(r"(\d(?:\.\d+)?)e(-?\d+)", r"$\1\\times10^{\2}$", out)


@dataclass
class Table:
    name: str
    columns: list[str]
    rows: list[list[str]]
    align: str  # LaTeX column spec, e.g. "lccc|ccc"
    groups: list[tuple[str, int]] | None = None  # header row above columns: (label, span)
    midrules_before: set[int] = field(default_factory=set)  # row indices preceded by \midrule
    notes: list[str] = field(default_factory=list)  # footnotes printed under the table
    title: str = ""  # "Table 2. ..." (the paper's numbering): a comment in LaTeX, a caption in HTML

    def __post_init__(self) -> None:
        n = len(self.columns)
        assert sum(1 for ch in self.align if ch.isalpha()) == n, (self.name, self.align, n)
        assert all(len(r) == n for r in self.rows), self.name
        assert self.groups is None or sum(s for _, s in self.groups) == n, self.name

    def to_latex(self) -> str:
        lines = [f"% {self.name}: generated by `geocond analyze`; needs \\usepackage{{booktabs}}"]
        if self.title:
            lines.append(f"% {self.title}")
        lines += [f"\\begin{{tabular}}{{{self.align}}}", r"\toprule"]
        if self.groups:
            # vertical rules of the column spec, per column index (rule after column i)
            rule_after = []
            for ch in self.align:
                if ch.isalpha():
                    rule_after.append(False)
                elif ch == "|" and rule_after:
                    rule_after[-1] = True
            cells, col = [], 0
            for label, span in self.groups:
                col += span
                bar = "|" if rule_after[col - 1] and col < len(self.columns) else ""
                if span == 1 and not bar:
                    cells.append(tex_escape(label))
                else:
                    cells.append(f"\\multicolumn{{{span}}}{{c{bar}}}{{{tex_escape(label)}}}")
            lines.append(" & ".join(cells) + r" \\")
        lines.append(" & ".join(tex_escape(c) for c in self.columns) + r" \\")
        lines.append(r"\midrule")
        for i, row in enumerate(self.rows):
            if i in self.midrules_before and i > 0:
                lines.append(r"\midrule")
            lines.append(" & ".join(tex_escape(c) for c in row) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}"]
        for note in self.notes:  # a paragraph under the tabular, as wide as the float around it
            lines.append(f"\\par\\smallskip{{\\footnotesize {tex_escape(note)}\\par}}")
        lines.append("")
        return "\n".join(lines)

    def to_html(self) -> str:
        import pandas as pd

        if self.groups:
            tuples, col = [], 0
            for label, span in self.groups:
                for j in range(span):
                    tuples.append((label, self.columns[col + j]))
                col += span
            cols = pd.MultiIndex.from_tuples(tuples)
        else:
            cols = pd.Index(self.columns)
        df = pd.DataFrame(self.rows, columns=cols)
        body = df.to_html(index=False, escape=True, border=0, classes="geocond-table")
        if self.title:
            body = f'<p class="geocond-caption">{html.escape(self.title)}</p>\n' + body
        body += "".join(f'\n<p class="geocond-note">{html.escape(note)}</p>' for note in self.notes)
        return (f"<!-- {html.escape(self.name)}: generated by geocond analyze -->\n"
                f"<html><head><meta charset=\"utf-8\"></head><body>\n{body}\n</body></html>\n")


# ---------------------------------------------------------------- the paper's tables
