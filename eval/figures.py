"""Figures and their data files: loss curves as CSV + PNG."""

from __future__ import annotations

import csv
from pathlib import Path

__all__ = ["save_loss_curve"]


def save_loss_curve(rows: list[tuple[int, float, float]], out_prefix: str | Path,
                    title: str) -> tuple[Path, Path]:
    """Write ``(epoch, loss, learning_rate)`` rows to ``PREFIX.csv`` and plot them to
    ``PREFIX.png`` (log-scale loss, like the paper's Fig. 11). Returns both paths."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = prefix.with_suffix(".csv"), prefix.with_suffix(".png")
    with csv_path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(["epoch", "loss", "learning_rate"])
        writer.writerows(rows)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r[0] + 1 for r in rows], [r[1] for r in rows])
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("training loss (standardised MSE)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return csv_path, png_path
