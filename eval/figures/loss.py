"""The loss curves (the paper's Figs. 11 and 12) and their data files.

* Fig. 11, :func:`lstm_loss_figure`: the LSTM knowledge base's training loss, epoch by epoch,
  one curve per training (each follows a human intervention). The losses are in the
  knowledge-base file: :meth:`KnowledgeBaseStore.training_losses
  <hmrcs_marl.agents.knowledge_base.store.KnowledgeBaseStore.training_losses>`.
* Fig. 12, :func:`td_loss_figure`: the RLTS's TD loss per gradient step with its running mean,
  titled with :func:`td_loss_title` (the run's scenario, human and seed, from its
  ``train_config.json``) and said in words by :func:`td_loss_summary`. The losses are the
  ``td_loss.csv`` that ``hmrcs train`` writes into its run folder (:func:`read_td_loss`); the
  shipped checkpoint holds no loss history. This is the one place Fig. 12 is drawn: ``hmrcs
  train``'s ``td_loss.png`` (:func:`write_run_td_loss`), ``hmrcs plot --td-loss`` and the
  reproduction report all call it (training, a lower layer, writes the data only).

Both use the style of the trace figures (:mod:`hmrcs_marl.eval.figures.paper`): a title that
names what was trained, labelled axes, a legend, a log-scale loss. :func:`save_loss_curve`
writes a training's rows as CSV and its figure as PNG, each atomically.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from hmrcs_marl.agents.knowledge_base.store import KnowledgeBaseStore
from hmrcs_marl.eval.figures.paper import new_figure
from hmrcs_marl.fileio import atomic_write, check_output
from hmrcs_marl.style import figure_bytes, save_figure

__all__ = ["save_loss_curve", "lstm_loss_figure", "td_loss_figure", "td_loss_title",
           "td_loss_trend", "td_loss_summary", "read_td_loss", "read_lstm_losses",
           "write_run_td_loss"]


def lstm_loss_figure(runs: dict[int, list[tuple[int, float, float]]], title: str) -> Any:
    """Fig. 11: the LSTM training loss per epoch, one line per training (``{run: [(epoch,
    loss, learning_rate), ...]}``; line gid ``lstm:RUN``), log scale.

    Raises:
        ValueError: no training to draw.
    """
    if not runs or not any(runs.values()):
        raise ValueError(f"{title}: no LSTM training to draw (the knowledge base has not "
                         "trained: no human intervention was memorized)")
    fig = new_figure(6.5, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    for n, (run, rows) in enumerate(sorted(runs.items())):
        ax.plot([r[0] + 1 for r in rows], [r[1] for r in rows], lw=1.2, gid=f"lstm:{run}",
                label=f"training {n + 1} (run {run}, {len(rows)} epochs)")
    _loss_axes(ax, "epoch", "training loss (standardised MSE)",
               f"{title}\nLSTM knowledge-base training loss (paper Fig. 11)")
    return fig


def td_loss_figure(losses: np.ndarray, title: str) -> Any:
    """Fig. 12: the TD loss per gradient step (line gid ``td``) and its running mean over about
    a two-hundredth of the steps (gid ``td_mean``, :func:`td_loss_trend`'s window), log scale,
    titled ``title`` (the run's :func:`td_loss_title`).

    Raises:
        ValueError: no loss to draw.
    """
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
    _loss_axes(ax, "gradient step", "TD loss (weighted mean squared TD error, eq 3)",
               f"{title}\nRLTS training loss (paper Fig. 12)")
    return fig


def _loss_axes(ax: Any, xlabel: str, ylabel: str, title: str) -> None:
    """What both loss curves share: a log loss axis, the labels, the title, a grid, a legend."""
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)


def write_run_td_loss(run: str | Path) -> Path | None:
    """A training run's ``td_loss.png``: Fig. 12 of its ``td_loss.csv``, titled from its
    ``train_config.json``, written atomically (replacing the run's own figure). ``hmrcs train``
    calls it after training. Returns the path, or None when the run has no gradient step yet
    (no ``td_loss.csv``, or an empty one; then there is no ``td_loss.png``).

    Raises:
        ValueError: ``td_loss.csv`` is not a training run's loss file.
    """
    csv_path, png_path = Path(run) / "td_loss.csv", Path(run) / "td_loss.png"
    losses = read_td_loss(csv_path) if csv_path.exists() else np.zeros(0)
    if losses.size == 0:  # (interrupted before the first gradient step: no curve to draw)
        png_path.unlink(missing_ok=True)
        return None
    return save_figure(td_loss_figure(losses, td_loss_title(csv_path)), png_path, checked=True)


def td_loss_title(path: str | Path) -> str:
    """The title of a ``td_loss.csv``'s Fig. 12: its run's scenario, supervisor, human and seed
    (``paper_sim, RLTS + scripted, seed 2``), read from the ``train_config.json`` that ``hmrcs
    train`` writes beside it; without one, the CSV's path, saying so."""
    config = Path(path).parent / "train_config.json"
    try:
        data = json.loads(config.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return f"training run {path} (no readable train_config.json beside it)"
    if not isinstance(data, dict):
        return f"training run {path} (no readable train_config.json beside it)"
    from hmrcs_marl.agents.train import run_label  # lazy: torch is the [rl] extra (agents.train)

    return run_label(data)


def td_loss_trend(losses: np.ndarray) -> tuple[int, float, float, float, int]:
    """What Fig. 12's running mean does: ``(k, first, last, peak, peak_step)`` — the window of
    the running mean (as drawn), its first and last values, its largest and the gradient step
    where that window ends.

    Raises:
        ValueError: no loss.
    """
    y = np.asarray(losses, dtype=float)
    if y.size == 0:
        raise ValueError("no TD loss")
    k = max(1, len(y) // 200)
    mean = np.convolve(y, np.ones(k) / k, mode="valid")
    top = int(np.argmax(mean))
    return k, float(mean[0]), float(mean[-1]), float(mean[top]), top + k


def td_loss_summary(losses: np.ndarray) -> str:
    """One sentence on Fig. 12's curve, from its numbers: where the running mean starts and
    ends, and whether that is the paper's convergence (the paper's Fig. 12 falls and
    flattens)."""
    k, first, last, peak, at = td_loss_trend(losses)
    n = len(np.asarray(losses))
    verb = "rises" if last > first else "falls"
    text = (f"Over {n} gradient steps the TD loss's running mean ({k} steps) {verb} from "
            f"{first:.3g} to {last:.3g} (largest {peak:.3g}, at step {at})")
    if last > first:
        text += "; it does not fall and flatten as the paper's Fig. 12 does (its convergence)"
    return text + "."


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
    if not Path(path).is_file():
        raise ValueError(f"{path}: no such knowledge-base file")
    with KnowledgeBaseStore(path, readonly=True) as store:
        return store.training_losses()


def save_loss_curve(rows: list[tuple[int, float, float]], out_prefix: str | Path,
                    title: str, *, force: bool = False, run: int = 0) -> tuple[Path, Path]:
    """Write one LSTM training's ``(epoch, loss, learning_rate)`` rows to ``PREFIX.csv`` and
    its Fig. 11 (:func:`lstm_loss_figure`) to ``PREFIX.png``, the curve labelled with its
    ``run`` (the knowledge base's run id, as :func:`read_lstm_losses` gives it, so this figure
    and the report's name the same training). Returns both paths.

    Both are checked before either is written (:func:`~hmrcs_marl.fileio.check_output`: an
    existing file is replaced only with ``force``) and written atomically.

    Raises:
        OutputError: a path must not be written.
    """
    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = prefix.with_suffix(".csv"), prefix.with_suffix(".png")
    for path in (csv_path, png_path):
        check_output(path, force=force, what="loss curve")
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(["epoch", "loss", "learning_rate"])
    writer.writerows(rows)
    png = figure_bytes(lstm_loss_figure({run: rows}, title))
    atomic_write(csv_path, text.getvalue())
    atomic_write(png_path, png)
    return csv_path, png_path
