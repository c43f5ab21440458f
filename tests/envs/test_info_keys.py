"""The same info keys, value types and shapes at reset and at every step, for every human model
(scripted, DDM, recorded, composed, per-robot operators, the shared operator, the operator pool)
and with the knowledge base: trainers such as TorchRL build their specs from the reset's infos
(``tests/envs/test_torchrl.py`` runs its ``check_env_specs`` on each of these)."""

import numpy as np
import pytest
from helpers.operators import CONFIGS, make_config

from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv


def _kind(value):
    """A value's type and shape, as a trainer's spec sees it."""
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value)
        return ("array", arr.dtype.kind, arr.shape)
    assert value is not None and not isinstance(value, str), value
    return (type(value).__name__,)


@pytest.mark.parametrize("config", CONFIGS)
def test_the_reset_gives_the_infos_of_every_step(config, tmp_path):
    human, overrides = make_config(config, tmp_path)
    env = hmrcs_v0.parallel_env(human=human, max_cycles=600, **overrides)
    obs, infos = env.reset(seed=0)
    want = {k: _kind(v) for k, v in infos["robot_0"].items()}
    assert all({k: _kind(v) for k, v in infos[a].items()} == want for a in infos)
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        obs, _, _, _, infos = env.step({a: int(rng.integers(3)) for a in env.agents})
        steps += 1
        for a, info in infos.items():
            assert {k: _kind(v) for k, v in info.items()} == want, (config, steps, a)
    assert steps == 600


@pytest.mark.parametrize("config", ["ddm", "pool", "kb", "recorded"])
def test_the_vector_env_reset_gives_the_infos_of_every_step(config, tmp_path):
    human, overrides = make_config(config, tmp_path)
    venv = HMRCSVectorEnv(2, human=human, max_cycles=50, **overrides)
    _, infos = venv.reset(seed=0)
    want = {k: (v.dtype.kind, v.shape) for k, v in infos.items()}
    rng = np.random.default_rng(0)
    for _ in range(120):  # over an auto-reset
        _, _, _, _, infos = venv.step(rng.integers(0, 3, (2, 3)))
        got = {k: (v.dtype.kind, v.shape) for k, v in infos.items()
               if k not in ("_final", "final_observation")}
        assert got == want
