"""EMG in ``exo analyze``: the blocks added to the document (:mod:`exo_cli.emg.report`) and
their tables on the terminal (per file and channel: the outcomes' mean +- SD over cycles, the
quality flags; with ``--compare``: measured beside predicted reductions)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any


def add_emg(doc: dict[str, Any], mvc: Sequence[Path], compare: Path | None) -> None:
    """EMG blocks of every file with an EMG stream; ``emg_compare`` against ``compare``."""
    from exo_cli.emg.report import attach_emg, compare_emg

    attach_emg(doc, list(mvc) or None)
    if compare is not None:
        doc["emg_compare"] = [compare_emg(f["path"], compare, list(mvc) or None) for f in doc["files"] if "emg" in f]


def _fmt(v: Any, digits: int = 1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def print_emg(doc: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    from exo_cli.emg.outcomes import names

    files = [f for f in doc["files"] if "emg" in f]
    if not files:
        return
    console = Console(highlight=False)
    if not console.is_terminal:
        console = Console(highlight=False, width=140)
    for f in files:
        e = f["emg"]
        keys = names(e["normalised"])
        t = Table(title=f"EMG: {Path(f['path']).name} (in {e['unit']}; mean +- SD over cycles)", title_justify="left")
        for col in ("channel", "phase", *keys, "quality"):
            t.add_column(col, justify="left" if col in ("channel", "phase", "quality") else "right")
        for label, phases in e["outcomes"].items():
            q = e["channels"][label]["quality"]
            flags = [k for k in ("flat", "saturated", "mains", "clock_offset_jump") if q[k]]
            flags += [f"gaps {q['gaps']}"] if q["gaps"] else []
            for pname, vals in phases.items():
                cells = [f"{_fmt(vals[k]['mean'])} +- {_fmt(vals[k]['sd'])}" for k in keys]
                t.add_row(label, pname, *cells, (", ".join(flags) or "ok") if pname == "flexion" else "")
        console.print(t)
    for c in doc.get("emg_compare", []):
        t = Table(
            title=f"EMG reduction: {Path(c['assisted']).name} against {Path(c['unassisted']).name} "
            f"(subject {c['subject']}, {c['outcome']})",
            title_justify="left",
        )
        cols = ["channel", "phase", "assisted", "unassisted", "measured %", "predicted F_e %"]
        truth = any("truth_activation_reduction_pct" in r for ch in c["channels"].values() for r in ch.values())
        cols += ["truth activation %"] if truth else []
        for col in cols:
            t.add_column(col, justify="left" if col in ("channel", "phase") else "right")
        for label, phases in c["channels"].items():
            for pname, r in phases.items():
                row = [
                    label,
                    pname,
                    _fmt(r[f"assisted_{c['outcome']}"]),
                    _fmt(r[f"unassisted_{c['outcome']}"]),
                    _fmt(r["measured_reduction_pct"]),
                    _fmt(r["predicted_reduction_pct"]),
                ]
                row += [_fmt(r.get("truth_activation_reduction_pct"))] if truth else []
                t.add_row(*row)
        console.print(t)
