"""The loss curves (the paper's Figs. 11 and 12) and their data files.

* Fig. 11, :func:`lstm_loss_figure`: the LSTM knowledge base's training loss, epoch by epoch,
  one curve per training (each follows a human intervention). The losses are in the
  knowledge-base file: :meth:`KnowledgeBaseStore.training_losses
  <hmrcs_marl.agents.kb_store.KnowledgeBaseStore.training_losses>`.
* Fig. 12, :func:`td_loss_figure`: the RLTS's TD loss per gradient step with its running mean.
  The losses are the ``td_loss.csv`` that ``hmrcs train`` writes into its run folder
  (:func:`read_td_loss`); the shipped checkpoint holds no loss history.

Both use the style of the trace figures (:mod:`hmrcs_marl.eval.plots`): a title that names
what was trained, labelled axes, a legend, a log-scale loss. :func:`save_loss_curve` writes a
training's rows as CSV and its figure as PNG, each atomically.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["save_loss_curve", "lstm_loss_figure", "td_loss_figure", "read_td_loss",
           "read_lstm_losses"]


def lstm_loss_figure(runs: dict[int, list[tuple[int, float, float]]], title: str) -> Any:
    """Fig. 11: the LSTM training loss per epoch, one line per training (``{run: [(epoch,
    loss, learning_rate), ...]}``; line gid ``lstm:RUN``), log scale.

    Raises:
        ValueError: no training to draw.
    """
    from hmrcs_marl.eval.plots import new_figure

    if not runs or not any(runs.values()):
        raise ValueError(f"{title}: no LSTM training to draw (the knowledge base has not "
                         "trained: no human intervention was memorized)")
    fig = new_figure(6.5, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    for n, (run, rows) in enumerate(sorted(runs.items())):
        ax.plot([r[0] + 1 for r in rows], [r[1] for r in rows], lw=1.2, gid=f"lstm:{run}",
                label=f"training {n + 1} (run {run}, {len(rows)} epochs)")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("training loss (standardised MSE)")
    ax.set_title(f"{title}\nLSTM knowledge-base training loss (paper Fig. 11)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def td_loss_figure(losses: np.ndarray, title: str) -> Any:
    """Fig. 12: the TD loss per gradient step (gid ``td``) and its running mean over about a
    two-hundredth of the steps (gid ``td_mean``), log scale.

    Raises:
        ValueError: no loss to draw.
    """
    from hmrcs_marl.eval.plots import new_figure

    y = np.asarray(losses, dtype=float)
    if y.size == 0:
        raise ValueError(f"{title}: no TD loss to draw")
    k = max(1, len(y) // 200)
    fig = new_figure(6.5, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    steps = np.arange(1, len(y) + 1)
    ax.plot(steps, y, lw=0.4, alpha=0.4, label="TD loss", gid="td")
    ax.plot(steps[k - 1:], np.convolve(y, np.ones(k) / k, mode="valid"), lw=1.4,
            label=f"running mean of {k} steps", gid="td_mean")
    ax.set_yscale("log")
    ax.set_xlabel("gradient step")
    ax.set_ylabel("TD loss (weighted mean squared TD error, eq 3)")
    ax.set_title(f"{title}\nRLTS training loss (paper Fig. 12)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def read_td_loss(path: str | Path) -> np.ndarray:
    """The TD losses of a training run's ``td_loss.csv`` (columns ``grad_step,td_loss``).

    Raises:
        ValueError: not such a file, naming the file and the line.
    """
    p = Path(path)
    with p.open(newline="") as f:
        reader = csv.reader(f)
        head = next(reader, None)
        if head != ["grad_step", "td_loss"]:
            raise ValueError(f"{p}:1: expected the header 'grad_step,td_loss' of a training "
                             f"run's td_loss.csv, got {','.join(head or [])!r}")
        values = []
        for n, row in enumerate(reader, start=2):
            try:
                values.append(float(row[1]))
            except (IndexError, ValueError):
                raise ValueError(f"{p}:{n}: td_loss: expected a number, got {row!r}") from None
    return np.array(values)


def read_lstm_losses(path: str | Path) -> dict[int, list[tuple[int, float, float]]]:
    """The LSTM trainings of a knowledge-base file, read only (``{run: rows}``).

    Raises:
        ValueError: the file is not a knowledge base (the store's own error).
    """
    from hmrcs_marl.agents.kb_store import KnowledgeBaseStore

    if not Path(path).is_file():
        raise ValueError(f"{path}: no such knowledge-base file")
    with KnowledgeBaseStore(path, readonly=True) as store:
        return store.training_losses()


def save_loss_curve(rows: list[tuple[int, float, float]], out_prefix: str | Path,
                    title: str, *, force: bool = False) -> tuple[Path, Path]:
    """Write one LSTM training's ``(epoch, loss, learning_rate)`` rows to ``PREFIX.csv`` and
    its Fig. 11 (:func:`lstm_loss_figure`) to ``PREFIX.png``. Returns both paths.

    Both are checked before either is written (:func:`~hmrcs_marl.fileio.check_output`: an
    existing file is replaced only with ``force``) and written atomically.

    Raises:
        OutputError: a path must not be written.
    """
    from hmrcs_marl.eval.plots import figure_bytes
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
    png = figure_bytes(lstm_loss_figure({0: rows}, title))
    atomic_write(csv_path, text.getvalue())
    atomic_write(png_path, png)
    return csv_path, png_path
