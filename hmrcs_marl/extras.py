"""The optional dependencies (setup.cfg's extras) and the one-line error when one is missing.

========  ==============================================  ===================================
extra     what needs it                                    modules
========  ==============================================  ===================================
rl        the RLTS, its training, the knowledge base       torch, rsl_rl, tensorboard
sweep     ``hmrcs sweep report`` / ``export --parquet``    scipy, rliable, pyarrow
ray       ``hmrcs sweep run --backend ray``                ray
video     ``--video`` (MP4 through ffmpeg; GIF)            imageio, imageio_ffmpeg
rllib     RLlib's PettingZoo wrapper and PPO (recipe);     ray.rllib
          ``--supervisor rllib:CHECKPOINT``
torchrl   TorchRL's env; ``--supervisor torchrl:FILE``     torchrl
benchmarl ``hmrcs_marl.envs.benchmarl`` (BenchMARL task);  torch, torchrl, benchmarl
          ``--supervisor benchmarl:PATH``
sb3       ``--supervisor sb3:FILE`` (Stable-Baselines3)    torch, stable_baselines3
operate   ``hmrcs operate`` (the browser console)          aiohttp
========  ==============================================  ===================================
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable

__all__ = ["MissingExtraError", "require_extra", "install_line"]

#: The display name of each optional module (the PyPI project a user recognises).
_NAMES = {"torch": "PyTorch", "rsl_rl": "rsl-rl-lib", "tensorboard": "TensorBoard",
          "scipy": "SciPy", "rliable": "rliable", "pyarrow": "pyarrow", "ray": "Ray",
          "imageio": "imageio", "imageio_ffmpeg": "imageio-ffmpeg", "torchrl": "TorchRL",
          "benchmarl": "BenchMARL", "aiohttp": "aiohttp",
          "stable_baselines3": "Stable-Baselines3"}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the ``pip install``."""


def install_line(extra: str) -> str:
    """The command that installs ``extra``: ``pip install 'hmrcs-marl[EXTRA]'``."""
    return f"pip install 'hmrcs-marl[{extra}]'"


def require_extra(what: str, extra: str, modules: Iterable[str]) -> None:
    """Import the modules of ``extra`` that ``what`` needs.

    Raises:
        MissingExtraError: one of them is not installed, e.g. "hmrcs sweep run --backend ray
            needs Ray: pip install 'hmrcs-marl[ray]'". A module that is installed but fails
            to import raises its own error.
    """
    for module in modules:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name is None or err.name.partition(".")[0] != module:
                raise  # installed, but something it imports is missing: not ours to name
            raise MissingExtraError(
                f"{what} needs {_NAMES.get(module, module)}: {install_line(extra)}") from err
