"""Tables as Markdown and LaTeX (booktabs), and one way to print numbers in them."""
from __future__ import annotations

import csv
import io
import math


def fmt(value, digits: int = 2) -> str:
    """A table cell: '–' for missing, 'nan'/'inf' spelled out, numbers with `digits` decimals."""
    if value is None:
        return "–"
    if isinstance(value, str):
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if not math.isfinite(value):
        return str(value)
    return f"{value:.{digits}f}"


def markdown(headers: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(fmt(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _tex(cell) -> str:
    return fmt(cell).replace("–", "--").replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")


def latex(headers: list[str], rows: list[list], caption: str, label: str) -> str:
    spec = "l" + "r" * (len(headers) - 1)
    body = [" & ".join(_tex(c) for c in r) + r" \\" for r in rows]
    return "\n".join([r"\begin{table}[t]", r"\centering", rf"\caption{{{caption}}}", rf"\label{{{label}}}",
                      rf"\begin{{tabular}}{{{spec}}}", r"\toprule", " & ".join(_tex(h) for h in headers) + r" \\",
                      r"\midrule", *body, r"\bottomrule", r"\end{tabular}", r"\end{table}", ""])


def to_csv(rows: list[dict]) -> str:
    """Rows of dicts as CSV; the columns are every key in first-seen order, blanks where a row lacks one."""
    columns = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()
