"""The demo's report folder: tables (CSV + Markdown, beside the paper's figures) and plots (PNG).

Plots use matplotlib's Agg backend (no screen needed).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

from tpc_hw.store import atomic_write_text

# The papers' figures (seed 002), for printing beside ours.
PAPER_TABLE_3_2 = {  # full set S success (%): 4 demos, 4 demos + refinement, 8 demos
    "ball": (71.4, 95.2, 66.7),
    "cylinder": (85.7, 100.0, 71.4),
    "tray_right": (76.2, 85.7, 76.2),
    "tray_left": (90.5, 90.5, 85.7),
}
PAPER_TABLE_3_3 = {  # normalised std dev x1e-2, full / position / orientation
    "4d": (1.4, 1.0, 2.5),
    "4d'": (1.0, 0.9, 1.5),
    "8d": (2.0, 1.5, 3.3),
}
PAPER_TABLE_3_4 = {  # sequential reuse, full set S (%), average of 3 learning trials
    "pi_b": 68.3,
    "pi_b'": 96.8,
    "pi_c": 85.7,
    "pi_c'": 93.7,
    "pi_r": 88.9,
    "pi_r'": 95.2,
    "pi_l": 92.1,
    "pi_l'": 93.7,
}
PAPER_TABLE_2_3 = {  # execution length as a fraction of plain GMR's: pi_lambda, pi_lambda,c
    "s1": (0.69, 0.66),
    "s2": (0.88, 0.88),
    "s3": (0.64, 0.67),
    "s4": (0.35, 0.27),
}


class Table:
    """A small table that renders to CSV, Markdown and the terminal."""

    def __init__(self, name: str, title: str, header: Sequence[str]) -> None:
        self.name = name
        self.title = title
        self.header = list(header)
        self.rows: list[list[str]] = []

    def add(self, *cells: object) -> None:
        self.rows.append([_fmt(c) for c in cells])

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.header)
        w.writerows(self.rows)
        return buf.getvalue()

    def markdown(self) -> str:
        lines = [
            f"### {self.title}",
            "",
            "| " + " | ".join(self.header) + " |",
            "|" + "---|" * len(self.header),
        ]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"

    def text(self) -> str:
        widths = [
            max(len(h), *(len(r[i]) for r in self.rows)) if self.rows else len(h)
            for i, h in enumerate(self.header)
        ]
        out = [self.title, "  ".join(h.ljust(w) for h, w in zip(self.header, widths, strict=True))]
        out += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in self.rows]
        return "\n".join(out)

    def save(self, folder: Path) -> None:
        atomic_write_text(folder / f"{self.name}.csv", self.csv())
        atomic_write_text(folder / f"{self.name}.md", self.markdown())


def _fmt(c: object) -> str:
    if isinstance(c, float):
        return f"{c:.1f}" if abs(c) >= 1 or c == 0 else f"{c:.2f}"
    return str(c)


def pct(mean_std: tuple[float, float] | float) -> str:
    if isinstance(mean_std, tuple):
        m, s = mean_std
        return f"{100 * m:.1f} ± {100 * s:.1f}"
    return f"{100 * mean_std:.1f}"
