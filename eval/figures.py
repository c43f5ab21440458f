"""Figures and their data files: loss curves as CSV + PNG, each written atomically."""

from __future__ import annotations

import csv
import io
from pathlib import Path

__all__ = ["save_loss_curve"]


def save_loss_curve(rows: list[tuple[int, float, float]], out_prefix: str | Path,
                    title: str, *, force: bool = False) -> tuple[Path, Path]:
    """Write ``(epoch, loss, learning_rate)`` rows to ``PREFIX.csv`` and plot them to
    ``PREFIX.png`` (log-scale loss, like the paper's Fig. 11). Returns both paths.

    Both are checked before either is written (:func:`~hmrcs_marl.fileio.check_output`: an
    existing file is replaced only with ``force``) and written atomically.

    Raises:
        OutputError: a path must not be written.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from hmrcs_marl.fileio import atomic_write, check_output

    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = prefix.with_suffix(".csv"), prefix.with_suffix(".png")
    for path in (csv_path, png_path):
        check_output(path, force=force, what="loss curve")
    text = io.StringIO()
    writer = csv.writer(text)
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
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    plt.close(fig)
    atomic_write(csv_path, text.getvalue())
    atomic_write(png_path, png.getvalue())
    return csv_path, png_path
