"""The kernel comparison as text: a Markdown table for people, a CSV for programs."""

from __future__ import annotations

import csv
import io
import math

from bicrl.compare.measure import COLUMNS, KernelComparison

__all__ = ["csv_text", "markdown_table"]

# (column, header, format) of the Markdown table.
_MARKDOWN = (
    ("sampler", "sampler", "{}"),
    ("draws", "draws x chains", None),
    ("wall_s", "wall s", "{:.3g}"),
    ("ess_bulk_penalty", "ESS bulk r_p", "{:.0f}"),
    ("ess_tail_penalty", "ESS tail r_p", "{:.0f}"),
    ("min_ess_constraints", "min ESS C", "{:.0f}"),
    ("min_ess_per_s", "min ESS/s", "{:.3g}"),
    ("evaluations_per_draw", "evals/draw", "{:.0f}"),
    ("min_ess_per_1k_evaluations", "min ESS/1k evals", "{:.3g}"),
    ("max_rhat", "max R-hat", "{:.3g}"),
    ("max_marginal_error", "max marg. err", "{:.3f}"),
    ("top_m_tpr", "top-m TPR", "{:.2f}"),
    ("top_m_fpr", "top-m FPR", "{:.2f}"),
)


def _cell(row: KernelComparison, column: str, fmt) -> str:
    if column == "draws":
        return f"{row.warmup}+{row.draws} x {row.chains}" if row.warmup else f"{row.draws} x {row.chains}"
    value = getattr(row, column)
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    if isinstance(value, float) and not math.isfinite(value):
        return "-"
    text = fmt.format(value)
    if column == "min_ess_constraints" and row.stuck_bits:
        text += f" ({row.stuck_bits} stuck)"
    if column == "sampler" and row.settings:
        text += f" ({row.settings})"
    return text


def markdown_table(rows) -> str:
    """The comparison as a Markdown table (``-``: does not apply; R-hat ``inf``: the chains never overlap)."""
    lines = [
        "| " + " | ".join(header for _, header, _ in _MARKDOWN) + " |",
        "|" + "|".join("---" for _ in _MARKDOWN) + "|",
    ]
    for row in rows:
        lines.append("| " + " | ".join(_cell(row, column, fmt) for column, _, fmt in _MARKDOWN) + " |")
    return "\n".join(lines) + "\n"


def csv_text(rows) -> str:
    """The comparison as CSV, one column per :data:`COLUMNS` field."""
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([f"{value:.6g}" if isinstance(value, float) else value for value in row])
    return buffer.getvalue()
