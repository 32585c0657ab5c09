"""Markdown for the studies' tables: one evaluation summary as a cell, rows as a table."""
from __future__ import annotations

from typing import Mapping, Sequence

NOT_RUN = "-"


def vpr_cell(summary: Mapping | None) -> str:
    """The best checkpoint's VPR with its trials, the predicate's success beside it (sim), and, where the
    sweep ran held-out trials, the chosen checkpoint's true success on them (the figure its choice did not see),
    with its Wilson 95% interval where the summary has one, and its VPR on them."""
    if summary is None:
        return NOT_RUN
    best = summary.get("best")
    if not best:
        return NOT_RUN
    text = f"{best['vpr']:.2f} ({best['positives']}/{best['n']})"
    success = best.get("true_success")
    text += f", true {success['positives']}/{success['n']}" if success else ""
    heldout = summary.get("best_heldout") or {}
    true = heldout.get("true_success")
    if not true:
        return text
    text += f"; held-out true {true['success']:.2f} ({true['positives']}/{true['n']})"
    text += f" [{true['ci_low']:.2f}, {true['ci_high']:.2f}]" if "ci_low" in true else ""
    return text + (f", VPR {heldout['vpr']:.2f} ({heldout['positives']}/{heldout['n']})" if "vpr" in heldout else "")


def markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def legend(scale_name: str) -> str:
    return (f"Each cell: the best checkpoint's VPR (four simulated evaluators, a trial counts when all four "
            f"vote positive) with its positive trials of n, then the task predicate's success (\"true\") and, "
            f"where the sweep ran them, the chosen checkpoint's true success on held-out trials (Wilson 95%) and its VPR on them; "
            f"scale `{scale_name}`. With a few trials per cell the intervals are wide: read differences "
            f"smaller than about 0.3 as noise.")
