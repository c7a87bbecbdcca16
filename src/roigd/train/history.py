"""The training log: a CSV of steps, losses, learning rate, speed and validation,
and a PNG of the loss and validation curves.

Both files are rewritten whole (atomically) each time, so a killed run leaves
complete files; on resume, rows after the checkpoint's step are dropped.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from roigd.errors import DataError  # noqa: E402
from roigd.fileio import atomic_open, atomic_write_text  # noqa: E402

LEADING_COLUMNS = ("step", "lr", "images_per_s", "loss")


def loss_column(name: str, prefix: str = "") -> str:
    """The log column of a named model loss (``loss_objectness``, ``det_loss_box_reg``, ...)."""
    return prefix + (name if "loss" in name and name != "loss" else f"loss_{name}")


@dataclass
class TrainingLog:
    """Rows of the CSV log, kept in memory; ``path`` the CSV, ``plot_path`` the PNG."""

    path: Path
    plot_path: Path
    rows: list[dict[str, float]] = field(default_factory=list)

    @classmethod
    def resume(cls, path: Path, plot_path: Path, up_to_step: int) -> "TrainingLog":
        """The log of an earlier run, keeping its rows with ``step <= up_to_step``."""
        log = cls(path, plot_path)
        if not path.is_file():
            return log
        with path.open(newline="", encoding="utf-8") as handle:
            for line, row in enumerate(csv.DictReader(handle), start=2):
                try:
                    values = {k: float(v) for k, v in row.items() if v not in ("", None)}
                except ValueError:
                    raise DataError(path, "not a number in the training log", line=line) from None
                if values.get("step", math.inf) <= up_to_step:
                    log.rows.append(values)
        return log

    def add(self, values: dict[str, float]) -> None:
        """Add a row (must hold ``step``); a row for the same step is merged into."""
        if self.rows and self.rows[-1]["step"] == values["step"]:
            self.rows[-1].update(values)
        else:
            self.rows.append(dict(values))

    def columns(self) -> list[str]:
        """Leading columns, then the others in order of first appearance."""
        names = list(LEADING_COLUMNS)
        for row in self.rows:
            names += [k for k in row if k not in names]
        return names

    def write(self) -> None:
        """Write the CSV (and the PNG) atomically."""
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=self.columns(), lineterminator="\n")
        writer.writeheader()
        for row in self.rows:
            writer.writerow({k: _fmt(v) for k, v in row.items()})
        atomic_write_text(self.path, buffer.getvalue())
        self.plot()

    def _series(self, name: str) -> tuple[list[float], list[float]]:
        pairs = [(r["step"], r[name]) for r in self.rows if name in r and math.isfinite(r[name])]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    def plot(self) -> None:
        """The PNG: training losses (log scale) on the left, validation on the right."""
        names = self.columns()
        losses = [n for n in names if "loss" in n and not n.startswith("val_")]
        vals = [n for n in names if n.startswith("val_")]
        fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
        for name in losses:
            xs, ys = self._series(name)
            if xs:
                left.plot(xs, ys, label=name, linewidth=2.0 if name == "loss" else 1.0)
        left.set_xlabel("step")
        left.set_ylabel("training loss")
        plotted = [v for n in losses for v in self._series(n)[1]]
        if plotted and min(plotted) > 0:
            left.set_yscale("log")
        for name in vals:
            xs, ys = self._series(name)
            if xs:
                right.plot(xs, ys, marker="o", label=name)
        right.set_xlabel("step")
        right.set_ylabel("validation")
        for ax in (left, right):
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
        fig.tight_layout()
        with atomic_open(self.plot_path, "wb") as handle:
            fig.savefig(handle, format="png", dpi=90)
        plt.close(fig)


def _fmt(value: float) -> str:
    if float(value).is_integer() and abs(value) < 1e15:
        return str(int(value))
    return f"{value:.6g}"
