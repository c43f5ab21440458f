"""The RLTS checkpoint file: its format, its atomic write, and the checks that read it back.

A checkpoint is what ``torch.save`` writes of :meth:`DQNAgents.state_dict
<hmrcs_marl.agents.dqn.DQNAgents.state_dict>`: a dict tagged ``format`` =
:data:`CHECKPOINT_FORMAT`, ``version`` = :data:`CHECKPOINT_VERSION`, with the fields of
:data:`_CHECKPOINT_FIELDS` (the env layout, the config, the stacked ``params`` and ``target``
tensors, the normaliser's buffers, ε and the step counters).

* :func:`write_torch_file` — ``torch.save`` to a temp file in the same folder, then a rename;
* :func:`read_torch_file` — ``torch.load`` with ``weights_only`` (tensors and plain data, no
  code run); every failure is one :class:`CheckpointError` line naming the file;
* :func:`read_checkpoint`, :func:`check_fields`, :func:`check_tensor`, :func:`check_tensors`,
  :func:`check_normalizer` — what :meth:`DQNAgents.load <hmrcs_marl.agents.dqn.DQNAgents.load>`
  checks before it uses a field: present, of its type, each tensor floating, of its shape and
  finite as float32. Each error names the file, the field or tensor and what was expected.

The PPO supervisor's file (:mod:`hmrcs_marl.agents.ppo`) is read by :func:`read_torch_file`
too.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch
from rsl_rl.modules import EmpiricalNormalization

from hmrcs_marl.validation import is_int

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "CheckpointError", "write_torch_file",
           "read_torch_file", "read_checkpoint", "check_fields", "check_tensor", "check_tensors",
           "check_normalizer"]

CHECKPOINT_FORMAT = "hmrcs-rlts-checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is invalid or does not fit the env; the message names the file and field."""


# ---------------------------------------------------------------------- writing and reading
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_torch_file(path: str | Path, state: Any) -> None:
    """``torch.save(state)`` to ``path`` atomically (a temp file in the same folder, given the
    usual mode, then renamed over ``path``; a failure leaves no temp file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        torch.save(state, tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_torch_file(p: str, what: str = "checkpoint") -> Any:
    """What ``torch.save`` wrote to ``p``, loaded safely (tensors and plain data only, no
    code run), or a one-line :class:`CheckpointError` naming the file and why: never torch's
    own message, which suggests loading the file unsafely. ``what`` names the file's kind
    (``checkpoint``, ``PPO supervisor``)."""
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{p}: no such {what}") from None
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise CheckpointError(f"{p}: cannot read: {reason[:1].lower()}{reason[1:]}") from None
    except Exception as err:  # torch raises many kinds for a non-checkpoint file
        if isinstance(err, pickle.UnpicklingError) and zipfile.is_zipfile(p):
            why = ("it holds objects other than tensors and plain data, which are never "
                   "loaded: they could run code")
        else:
            why = f"not a torch file, or truncated: {type(err).__name__}"
        raise CheckpointError(f"{p}: not a readable {what} ({why})") from None


def read_checkpoint(p: str) -> dict[str, Any]:
    """The checkpoint's dict (:func:`read_torch_file`), or a CheckpointError naming the file
    and why."""
    state = read_torch_file(p)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{p}: format: not an {CHECKPOINT_FORMAT} file")
    return state


# ---------------------------------------------------------------------- the checks
def _describe(value: Any) -> str:
    """``type (repr)`` for a short scalar, else the type's name (for error messages)."""
    name = type(value).__name__
    if isinstance(value, (bool, int, float, str)) and len(repr(value)) <= 40:
        return f"{name} ({value!r})"
    return name


def _shape(shape: Any) -> str:
    return f"[{', '.join(str(n) for n in shape)}]"


#: Fields a checkpoint must hold (besides ``format``): a check and what it expects.
_CHECKPOINT_FIELDS: dict[str, tuple[Any, str]] = {
    "version": (lambda v: True, "the version"),
    "scenario": (lambda v: isinstance(v, str), "a string"),
    "obs_dim": (lambda v: is_int(v) and v >= 1, "a positive integer"),
    "num_actions": (lambda v: is_int(v) and v >= 1, "a positive integer"),
    "num_agents": (lambda v: is_int(v) and v >= 1, "a positive integer"),
    "seed": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
    "config": (lambda v: isinstance(v, dict), "a table (dict)"),
    "params": (lambda v: isinstance(v, dict), "a table (dict) of tensors"),
    "target": (lambda v: isinstance(v, dict), "a table (dict) of tensors"),
    "normalizer": (lambda v: isinstance(v, dict), "a table (dict) of tensors"),
    "epsilon": (lambda v: True, "a tensor"),  # checked with the tensors
    "env_steps": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
    "grad_steps": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
}


def check_fields(p: str, state: dict[str, Any]) -> None:
    """Every field is present and of its type (tensors are checked by :func:`check_tensor`)."""
    for name in _CHECKPOINT_FIELDS:
        if name not in state:
            raise CheckpointError(f"{p}: missing field {name!r}")
    if state["version"] != CHECKPOINT_VERSION:
        raise CheckpointError(f"{p}: version: expected {CHECKPOINT_VERSION}, got "
                              f"{state['version']!r}")
    for name, (ok, expected) in _CHECKPOINT_FIELDS.items():
        if not ok(state[name]):
            raise CheckpointError(f"{p}: {name}: expected {expected}, got "
                                  f"{_describe(state[name])}")


def check_tensor(p: str, where: str, value: Any, shape: tuple[int, ...], *,
                 nonneg: bool = False, unit_interval: bool = False) -> None:
    """A dense floating tensor of ``shape``, finite as float32 (what the network computes in)."""
    want = f"a floating tensor of shape {_shape(shape)}"
    if not isinstance(value, torch.Tensor) or value.layout != torch.strided:
        raise CheckpointError(f"{p}: {where}: expected {want}, got {_describe(value)}")
    if not value.is_floating_point():
        raise CheckpointError(f"{p}: {where}: expected a floating tensor, got {value.dtype}")
    if tuple(value.shape) != shape:
        raise CheckpointError(f"{p}: {where}: expected shape {_shape(shape)}, got "
                              f"{_shape(value.shape)}")
    bad = int((~torch.isfinite(value.to(torch.float32))).sum())
    if bad:
        raise CheckpointError(f"{p}: {where}: expected finite values, found {bad} NaN or "
                              f"infinite of {value.numel()} (as float32)")
    if nonneg and bool((value < 0).any()):
        raise CheckpointError(f"{p}: {where}: expected values >= 0 (a variance or a standard "
                              f"deviation), found {int((value < 0).sum())} negative")
    if unit_interval and bool(((value < 0) | (value > 1)).any()):
        raise CheckpointError(f"{p}: {where}: expected values in [0, 1] (a probability per "
                              f"agent), got {value.tolist()}")


def check_tensors(p: str, group: str, tensors: dict[str, Any],
                  shapes: dict[str, tuple[int, ...]], *, nonneg: tuple[str, ...] = (),
                  other: tuple[str, ...] = ()) -> None:
    """Every tensor of ``shapes`` is in ``tensors`` and valid; no unknown one (``other`` are
    checked by the caller)."""
    for name, shape in shapes.items():
        if name not in tensors:
            raise CheckpointError(f"{p}: {group}: missing tensor {name!r} (expected a floating "
                                  f"tensor of shape {_shape(shape)})")
        check_tensor(p, f"{group}.{name}", tensors[name], shape, nonneg=name in nonneg)
    unknown = sorted(set(tensors) - set(shapes) - set(other), key=str)
    if unknown:
        raise CheckpointError(f"{p}: {group}.{unknown[0]}: unknown tensor (the network has "
                              f"{', '.join([*shapes, *other])})")


def check_normalizer(p: str, normalizer: dict[str, Any], num_agents: int, obs_dim: int) -> None:
    """The rsl_rl ``EmpiricalNormalization`` buffers: its floating statistics (``_mean``,
    ``_var``, ``_std`` ``[1, K, D]``; variance and std >= 0) and integer counters (``count``,
    a scalar >= 0), the names and shapes taken from the installed rsl_rl."""
    with torch.device("meta"):
        reference = EmpiricalNormalization((num_agents, obs_dim)).state_dict()
    statistics = {n: tuple(t.shape) for n, t in reference.items() if t.is_floating_point()}
    counters = {n: tuple(t.shape) for n, t in reference.items() if n not in statistics}
    check_tensors(p, "normalizer", normalizer, statistics, nonneg=("_var", "_std"),
                  other=tuple(counters))
    for name, shape in counters.items():
        count = normalizer.get(name)
        if (not isinstance(count, torch.Tensor) or tuple(count.shape) != shape
                or count.is_floating_point() or count.is_complex() or count.dtype == torch.bool
                or bool((count < 0).any())):
            got = (f"{count.dtype} {count.tolist()}" if isinstance(count, torch.Tensor)
                   else _describe(count))
            raise CheckpointError(f"{p}: normalizer.{name}: expected an integer tensor >= 0 "
                                  f"of shape {_shape(shape)}, got {got}")
