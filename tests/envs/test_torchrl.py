"""TorchRL's PettingZoo wrapper over hmrcs_v0: its specs pass check_env_specs (one group of the
three robots, the mask, the state, every info numeric) with every human model, the operator
pool and the knowledge base, and a collector gathers frames."""

import pytest
import torch
from helpers.operators import CONFIGS, assert_operator_keys, make_config
from torchrl.collectors import Collector
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from hmrcs_marl.envs import hmrcs_v0


def _env(max_cycles: int = 40) -> PettingZooWrapper:
    return PettingZooWrapper(hmrcs_v0.parallel_env(max_cycles=max_cycles), use_mask=True,
                             return_state=True, seed=0)


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_wrapper_specs_pass_check_env_specs():
    env = _env()
    assert env.group_map == {"robot": ["robot_0", "robot_1", "robot_2"]}
    check_env_specs(env)
    spec = env.observation_spec
    assert spec["state"].shape == (70,)
    assert spec["robot", "observation"].shape == (3, 21)
    # the operator state (an int code) is what a trainer masks HT/KT steps with
    assert ("robot", "info", "intervention") in spec.keys(True, True)
    assert ("robot", "mask") in spec.keys(True, True)


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_a_collector_runs_over_an_episode_end():
    env = _env(max_cycles=30)
    collector = Collector(env, policy=None, frames_per_batch=40, total_frames=80)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    batch = batches[0]
    assert batch["next", "robot", "reward"].shape == (40, 3, 1)
    assert batch["next", "done"].sum() == 1  # the truncation at step 30, then a reset
    assert torch.isfinite(batch["next", "state"]).all()
    intervention = batch["next", "robot", "info", "intervention"]
    assert ((intervention >= 0) & (intervention <= 3)).all()


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
@pytest.mark.parametrize("config", CONFIGS)
def test_check_env_specs_passes_with_every_human_model(config, tmp_path):
    # docs/trainers.md's recipe with human="ddm" raised "'NoneType' object does not support
    # item assignment": ddm_evidence was in the infos from step 1 but not at reset
    human, overrides = make_config(config, tmp_path)
    env = PettingZooWrapper(hmrcs_v0.parallel_env(human=human, max_cycles=40, **overrides),
                            use_mask=True, return_state=True, seed=0)
    check_env_specs(env)
    keys = set(env.observation_spec["robot", "info"].keys())
    assert_operator_keys(config, keys)
