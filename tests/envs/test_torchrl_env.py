"""The native batched TorchRL env (hmrcs_marl.envs.torchrl.HMRCSTorchRLEnv): its specs pass
check_env_specs with every human model, the operator pool and the knowledge base; its rollouts
are the vector env's bit for bit; partial resets, seeds, the operator-driven flag, a collector;
and its two shortcuts equal TorchRL's own code."""

import numpy as np
import pytest
import torch
from helpers import ROOT
from helpers.operators import CONFIGS, assert_operator_keys, make_config
from tensordict import TensorDict
from torchrl.collectors import SyncDataCollector
from torchrl.envs import EnvBase
from torchrl.envs.utils import check_env_specs

from hmrcs_marl.envs.torchrl import GROUP, HMRCSTorchRLEnv
from hmrcs_marl.envs.vector import HMRCSVectorEnv

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning",
                                        "ignore:.*nobody takes a robot over")

TRAP = ROOT / "tests" / "data" / "trap.toml"  # one robot in distress within a second


def _actions(seed: int, steps: int, worlds: int, robots: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 3, (steps, worlds, robots))


def _rollout(env: HMRCSTorchRLEnv, actions: np.ndarray):
    """TorchRL's own loop (step_and_maybe_reset) with the given orders."""
    td, out = env.reset(), []
    for a in actions:
        td.set((GROUP, "action"), torch.from_numpy(a))
        data, td = env.step_and_maybe_reset(td)
        out.append(data)
    return torch.stack(out, dim=1)


def test_the_layout_is_the_robot_group_the_state_and_the_dones():
    env = HMRCSTorchRLEnv(2, max_cycles=12, seed=0)
    assert env.batch_size == (2,) and env.group_map == {GROUP: ["robot_0", "robot_1", "robot_2"]}
    obs = env.full_observation_spec
    assert obs[GROUP, "observation"].shape == (2, 3, 21)
    assert obs["state"].shape == (2, 70)
    assert obs[GROUP, "mask"].dtype == obs[GROUP, "operator_driven"].dtype == torch.bool
    assert obs[GROUP, "info", "intervention"].shape == (2, 3)
    assert obs[GROUP, "info", "position"].shape == (2, 3, 2)
    action = env.full_action_spec[GROUP, "action"]
    assert action.shape == (2, 3) and action.space.n == 3 and action.dtype == torch.int64
    assert env.full_reward_spec[GROUP, "reward"].shape == (2, 3, 1)
    assert set(env.done_keys) == {"done", "terminated", "truncated", (GROUP, "done"),
                                  (GROUP, "terminated"), (GROUP, "truncated")}
    assert env.full_done_spec["done"].shape == (2, 1)
    assert env.full_done_spec[GROUP, "done"].shape == (2, 3, 1)


@pytest.mark.parametrize("config", CONFIGS)
def test_check_env_specs_passes_with_every_human_model(config, tmp_path):
    human, overrides = make_config(config, tmp_path)
    env = HMRCSTorchRLEnv(2, human=human, max_cycles=12, seed=0, **overrides)
    check_env_specs(env)
    keys = set(env.observation_spec[GROUP, "info"].keys())
    vec = HMRCSVectorEnv(2, human=human, max_cycles=12, **overrides)
    assert keys == set(vec.reset(seed=0)[1])  # every info of the vector env, at every step
    assert_operator_keys(config, keys)
    data = env.rollout(15, break_when_any_done=False)  # over the truncation at step 12
    assert set(data["next", GROUP, "info"].keys()) == keys


def test_rollouts_are_the_vector_envs_bit_for_bit():
    # paper_experiment: UWB noise and disturbances, so every world's draws show
    B, T, seed = 3, 20, 11
    actions = _actions(1, T, B)
    env = HMRCSTorchRLEnv(B, scenario="paper_experiment", max_cycles=8, seed=seed)
    data = _rollout(env, actions)
    vec = HMRCSVectorEnv(B, scenario="paper_experiment", max_cycles=8)  # auto-resets
    obs, infos = vec.reset(seed=seed)
    for t in range(T):
        step = data[:, t]
        assert torch.equal(step[GROUP, "observation"], torch.from_numpy(obs))
        assert torch.equal(step["state"], torch.from_numpy(vec.state()))
        obs, reward, terminated, truncated, infos = vec.step(actions[t])
        final = infos.get("final_observation", obs)  # the last one, before an auto-reset
        nxt = step["next"]
        assert torch.equal(nxt[GROUP, "observation"], torch.from_numpy(final))
        assert torch.equal(nxt[GROUP, "reward"][..., 0], torch.from_numpy(reward))
        assert torch.equal(nxt[GROUP, "terminated"][..., 0], torch.from_numpy(terminated))
        assert torch.equal(nxt[GROUP, "truncated"][..., 0], torch.from_numpy(truncated))
        assert torch.equal(nxt["done"][:, 0], torch.from_numpy(infos["_final"]))
        assert torch.equal(nxt[GROUP, "info", "intervention"],
                           torch.from_numpy(infos["intervention"].astype(np.float32)))
    assert data["next", "done"].sum() == 2 * B  # each world truncated at steps 8 and 16


def test_the_same_seed_repeats_a_rollout_and_another_seed_does_not():
    actions = _actions(2, 12, 2)

    def run(seed):
        env = HMRCSTorchRLEnv(2, scenario="paper_experiment", max_cycles=5)
        env.set_seed(seed)
        return _rollout(env, actions)

    a, b, c = run(4), run(4), run(5)
    for key in [(GROUP, "observation"), ("next", GROUP, "observation"), ("next", GROUP, "reward"),
                ("next", "done"), ("next", "state")]:
        assert torch.equal(a[key], b[key]), key
    assert not torch.equal(a["next", GROUP, "observation"], c["next", GROUP, "observation"])
    obs = a["next", GROUP, "observation"]
    assert not torch.equal(obs[0], obs[1])  # the worlds draw apart
    assert not torch.equal(obs[:, 5], obs[:, 0])  # and each episode anew


def test_a_partial_reset_restarts_only_those_worlds_from_their_next_seed():
    B, seed = 3, 9
    env = HMRCSTorchRLEnv(B, scenario="paper_experiment", max_cycles=50, seed=seed)
    td = env.reset()
    for a in _actions(3, 6, B):
        td.set((GROUP, "action"), torch.from_numpy(a))
        _, td = env.step_and_maybe_reset(td)
    before = td[GROUP, "observation"].clone()
    td.set("_reset", torch.tensor([[True], [False], [True]]))
    out = env.reset(td)
    assert "_reset" not in out.keys()
    assert torch.equal(out[GROUP, "observation"][1], before[1])  # world 1 goes on
    assert (out["state"][[0, 2], 0] == 0).all() and out["state"][1, 0] > 0  # the time
    for w in (0, 2):  # world w's second episode: the next child of its root
        second = np.random.SeedSequence(seed).spawn(B)[w].spawn(1)[0]
        first_obs, _ = HMRCSVectorEnv(1, scenario="paper_experiment").reset(seed=[second])
        assert torch.equal(out[GROUP, "observation"][w], torch.from_numpy(first_obs[0]))
        assert not torch.equal(out[GROUP, "observation"][w], before[w])
    assert not out["done"].any() and not out[GROUP, "done"].any()
    td.set((GROUP, "action"), torch.zeros(B, 3, dtype=torch.int64))
    env.step(td)  # and the env steps on from there


def test_operator_driven_marks_the_steps_an_operator_drove():
    env = HMRCSTorchRLEnv(2, scenario=TRAP, human="scripted", max_cycles=200, seed=0)
    data = _rollout(env, np.ones((180, 2, 1), dtype=np.int64))  # OT: help comes at ~170
    driven = data["next", GROUP, "operator_driven"]
    status = data["next", GROUP, "info", "intervention"]
    assert torch.equal(driven, status >= 2)  # human (2) or memory (3)
    assert driven.any() and not driven[:, 0].any()
    assert not data[GROUP, "operator_driven"][:, 0].any()  # at the reset: nobody has acted


def test_a_collector_gathers_frames_with_a_random_policy():
    env = HMRCSTorchRLEnv(4, max_cycles=10, seed=0)
    collector = SyncDataCollector(env, policy=None, frames_per_batch=4 * 15, total_frames=120,
                                  device="cpu")
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    batch = batches[0]
    assert batch.batch_size == (4, 15)
    assert batch["next", GROUP, "reward"].shape == (4, 15, 3, 1)
    assert batch["next", "done"].sum() == 4  # every world truncated once, at step 10
    assert torch.isfinite(batch["next", "state"]).all() and batch[GROUP, "mask"].all()
    traj = batch["collector", "traj_ids"]
    assert (traj[:, 10] != traj[:, 9]).all()  # a new trajectory after each reset


def test_the_shortcuts_equal_torchrls_own_step_bookkeeping():
    env = HMRCSTorchRLEnv(2, max_cycles=12, seed=0)
    td = env.reset()
    td.set(("collector", "traj_ids"), torch.arange(2))
    td.set((GROUP, "logits"), torch.zeros(2, 3, 3))  # a policy's own output
    env.rand_action(td)
    out = env.step(td)
    generic = EnvBase._step_mdp.fget(env)
    assert env._step_mdp is not generic
    ours, theirs = env._step_mdp(out), generic(out)
    assert set(ours.keys(True, True)) == set(theirs.keys(True, True))
    for key in theirs.keys(True, True):
        assert ours.get(key) is theirs.get(key), key  # the same tensors, no copy
    assert ours[GROUP].batch_size == theirs[GROUP].batch_size == (2, 3)
    # a tensordict with named dimensions goes TorchRL's way
    named = out.clone().refine_names("worlds")
    assert set(env._step_mdp(named).keys(True, True)) == set(theirs.keys(True, True))
    # the step's output is complete: TorchRL's completion changes nothing
    nxt = out["next"]
    completed = EnvBase._step_proc_data(env, nxt.clone(False))
    assert set(completed.keys(True, True)) == set(nxt.keys(True, True))
    for key in nxt.keys(True, True):
        assert completed.get(key).shape == nxt.get(key).shape, key


def test_bad_arguments_are_the_vector_envs_errors():
    with pytest.raises(ValueError, match="num_worlds"):
        HMRCSTorchRLEnv(0)
    env = HMRCSTorchRLEnv(2, max_cycles=5)
    td = env.reset()
    td.set((GROUP, "action"), torch.full((2, 3), 7))
    with pytest.raises(ValueError, match="must be in"):
        env.step(td)


def test_a_td_without_reset_signal_resets_every_world():
    env = HMRCSTorchRLEnv(2, scenario="paper_experiment", max_cycles=30, seed=1)
    td = env.reset()
    td.set((GROUP, "action"), torch.zeros(2, 3, dtype=torch.int64))
    env.step(td)
    again = env.reset(TensorDict({}, batch_size=[2]))
    assert (again["state"][:, 0] == 0).all()
