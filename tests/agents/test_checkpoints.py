"""RLTS checkpoints: every field and tensor the model needs is checked at load, by name.

Each bad checkpoint is the shipped one with one thing changed, written with ``torch.save``.
"""

import copy

import numpy as np
import pytest
import torch

from hmrcs_marl.agents.checkpoint import CheckpointError
from hmrcs_marl.agents.dqn import DQNAgents, DuelingQNetwork
from hmrcs_marl.checkpoints import shipped_checkpoint

K, D, A = 3, 21, 3  # the shipped checkpoint: 3 robots, 21 observations, 3 orders


@pytest.fixture(scope="module")
def shipped_state():
    return torch.load(shipped_checkpoint(), map_location="cpu", weights_only=True)


@pytest.fixture
def state(shipped_state):
    return copy.deepcopy(shipped_state)


def _save(tmp_path, state, name="bad.pt"):
    path = tmp_path / name
    torch.save(state, path)
    return path


def _refused(tmp_path, state, message):
    path = _save(tmp_path, state)
    with pytest.raises(CheckpointError, match=r"bad\.pt: " + message):
        DQNAgents.load(path)


# ----------------------------------------------------------------------------- the shipped one


def test_the_shipped_checkpoint_loads_every_tensor_as_stored(shipped_state, tmp_path):
    agents = DQNAgents.load(shipped_checkpoint(), obs_dim=D, num_actions=A, num_agents=K)
    for group in ("params", "target"):
        for name, tensor in shipped_state[group].items():
            assert torch.equal(getattr(agents, group)[name].detach(), tensor), (group, name)
    for name, tensor in shipped_state["normalizer"].items():
        assert torch.equal(agents.normalizer.state_dict()[name], tensor), name
    np.testing.assert_array_equal(agents.epsilon, shipped_state["epsilon"].numpy())
    assert (agents.stats.env_steps, agents.stats.grad_steps) == (3500, 3485)
    # and it acts as K separate torch networks with these weights (an independent oracle)
    obs = np.random.default_rng(0).normal(size=(64, K, D)).astype(np.float32)
    q = agents.q_values(obs)
    nz = shipped_state["normalizer"]
    x = (torch.as_tensor(obs) - nz["_mean"]) / (nz["_std"] + agents.normalizer.eps)
    for k in range(K):
        net = DuelingQNetwork(D, A, (128, 128))
        net.load_state_dict({n: t[k] for n, t in shipped_state["params"].items()})
        with torch.no_grad():
            np.testing.assert_allclose(q[:, k], net(x[:, k]).numpy(), rtol=1e-5, atol=1e-5)
    # a re-save by torch.save loads to the same actions
    again = DQNAgents.load(_save(tmp_path, shipped_state, "copy.pt"))
    np.testing.assert_array_equal(again.q_values(obs), q)
    again.explore = agents.explore = False
    np.testing.assert_array_equal(again.act_batch(obs), agents.act_batch(obs))


# ----------------------------------------------------------------------------- tensors


def test_empty_params_are_refused(tmp_path, state):
    state["params"] = {}
    _refused(tmp_path, state, r"params: missing tensor 'trunk\.0\.weight' \(expected a floating "
                              r"tensor of shape \[3, 128, 21\]\)")


@pytest.mark.parametrize("group", ["params", "target"])
@pytest.mark.parametrize("name", ["trunk.2.bias", "advantage.weight"])
def test_a_missing_tensor_is_named(tmp_path, state, group, name):
    del state[group][name]
    _refused(tmp_path, state, rf"{group}: missing tensor '{name}'")


@pytest.mark.parametrize("group", ["params", "target"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_weights_are_refused(tmp_path, state, group, bad):
    state[group]["value.bias"][1, 0] = bad
    _refused(tmp_path, state, rf"{group}\.value\.bias: expected finite values, found 1 NaN or "
                              r"infinite")


def test_float64_weights_beyond_float32_are_refused(tmp_path, state):
    w = state["params"]["trunk.0.weight"].double()
    w[0, 0, 0] = 1e300  # finite in float64, inf once copied into the float32 network
    state["params"]["trunk.0.weight"] = w
    _refused(tmp_path, state, r"params\.trunk\.0\.weight: expected finite values")


@pytest.mark.parametrize(
    ("name", "shape", "expected"),
    [
        ("trunk.0.weight", (3, 128, 20), r"\[3, 128, 21\]"),
        ("trunk.0.weight", (128, 21), r"\[3, 128, 21\]"),  # one agent's, not stacked
        ("advantage.bias", (3, 4), r"\[3, 3\]"),
        ("value.weight", (2, 1, 128), r"\[3, 1, 128\]"),
    ],
)
def test_a_tensor_of_the_wrong_shape_is_refused(tmp_path, state, name, shape, expected):
    state["params"][name] = torch.zeros(shape)
    _refused(tmp_path, state, rf"params\.{name}: expected shape {expected}, got "
                              rf"\[{', '.join(map(str, shape))}\]")


def test_a_tensor_that_is_not_floating_is_refused(tmp_path, state):
    state["params"]["trunk.0.bias"] = torch.zeros((3, 128), dtype=torch.int64)
    _refused(tmp_path, state, r"params\.trunk\.0\.bias: expected a floating tensor, got "
                              r"torch\.int64")


def test_a_tensor_that_is_not_a_tensor_is_refused(tmp_path, state):
    state["params"]["trunk.0.bias"] = [0.0] * 128
    _refused(tmp_path, state, r"params\.trunk\.0\.bias: expected a floating tensor of shape "
                              r"\[3, 128\], got list")


def test_an_unknown_tensor_is_refused(tmp_path, state):
    state["params"]["trunk.4.weight"] = torch.zeros(3, 3)
    _refused(tmp_path, state, r"params\.trunk\.4\.weight: unknown tensor \(the network has "
                              r"trunk\.0\.weight, ")


@pytest.mark.parametrize("name", ["_mean", "_var", "_std"])
def test_the_normalizer_is_checked_too(tmp_path, state, name):
    bad = copy.deepcopy(state)
    bad["normalizer"][name][0, 2, 5] = float("nan")
    _refused(tmp_path, bad, rf"normalizer\.{name}: expected finite values")
    bad = copy.deepcopy(state)
    bad["normalizer"][name] = torch.ones(1, 3, 20)
    _refused(tmp_path, bad, rf"normalizer\.{name}: expected shape \[1, 3, 21\], got \[1, 3, 20\]")
    bad = copy.deepcopy(state)
    del bad["normalizer"][name]
    _refused(tmp_path, bad, rf"normalizer: missing tensor '{name}'")


def test_a_negative_normalizer_variance_is_refused(tmp_path, state):
    state["normalizer"]["_std"][0, 0, 0] = -1.0
    _refused(tmp_path, state, r"normalizer\._std: expected values >= 0")


def test_the_normalizer_count_is_a_non_negative_integer(tmp_path, state):
    bad = copy.deepcopy(state)
    bad["normalizer"]["count"] = torch.tensor(-3)
    _refused(tmp_path, bad, r"normalizer\.count: expected an integer tensor >= 0 of shape \[\], "
                            r"got torch\.int64 -3")
    bad = copy.deepcopy(state)
    bad["normalizer"]["count"] = torch.tensor(3.0)
    _refused(tmp_path, bad, r"normalizer\.count: expected an integer tensor")
    del state["normalizer"]["count"]
    _refused(tmp_path, state, r"normalizer\.count: expected an integer tensor .*got NoneType")


# ----------------------------------------------------------------------------- fields

FIELDS = ["version", "scenario", "obs_dim", "num_actions", "num_agents", "seed", "config",
          "params", "target", "normalizer", "epsilon", "env_steps", "grad_steps"]


@pytest.mark.parametrize("field", FIELDS)
def test_a_missing_field_is_named(tmp_path, state, field):
    del state[field]
    _refused(tmp_path, state, rf"missing field '{field}'")


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("epsilon", 0.47, r"epsilon: expected a floating tensor of shape \[3\], got float"),
        ("epsilon", torch.tensor([0.5, 0.5]), r"epsilon: expected shape \[3\], got \[2\]"),
        ("epsilon", torch.tensor([0.5, 1.5, 0.5], dtype=torch.float64),
         r"epsilon: expected values in \[0, 1\]"),
        ("obs_dim", "21", r"obs_dim: expected a positive integer, got str \('21'\)"),
        ("obs_dim", 21.0, r"obs_dim: expected a positive integer, got float"),
        ("num_agents", True, r"num_agents: expected a positive integer, got bool"),
        ("num_actions", 0, r"num_actions: expected a positive integer, got int \(0\)"),
        ("seed", -1, r"seed: expected an integer >= 0, got int \(-1\)"),
        ("env_steps", 1.5, r"env_steps: expected an integer >= 0, got float"),
        ("grad_steps", None, r"grad_steps: expected an integer >= 0, got NoneType"),
        ("scenario", 7, r"scenario: expected a string, got int"),
        ("config", [1, 2], r"config: expected a table \(dict\), got list"),
        ("params", torch.zeros(3), r"params: expected a table \(dict\) of tensors, got Tensor"),
        ("normalizer", None, r"normalizer: expected a table \(dict\) of tensors, got NoneType"),
    ],
)
def test_a_field_of_the_wrong_type_is_named_with_the_expected_type(tmp_path, state, field,
                                                                   value, expected):
    state[field] = value
    _refused(tmp_path, state, expected)


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("hidden_dims", 128, r"config: DQNConfig: hidden_dims: expected a non-empty list of "
                             r"positive integers, got 128"),
        ("hidden_dims", [], r"config: DQNConfig: hidden_dims: expected a non-empty list"),
        ("hidden_dims", [128, 0], r"config: DQNConfig: hidden_dims: expected a non-empty list"),
        ("activation", 3, r"config: DQNConfig: activation: expected a string, got 3"),
        ("activation", "wiggle", r"config: activation: .*wiggle"),
        ("learning_rate", float("nan"), r"config: DQNConfig: learning_rate must be a finite "
                                        r"number, got nan"),
        ("epsilon_decay", float("inf"), r"config: DQNConfig: epsilon_decay must be a finite"),
        ("batch_size", 0, r"config: DQNConfig: batch_size must be >= 1, got 0"),
        ("target_update_interval", 0, r"config: DQNConfig: target_update_interval must be >= 1"),
        ("learning_starts", -5, r"config: DQNConfig: learning_starts must be >= 0, got -5"),
    ],
)
def test_a_bad_network_config_is_refused(tmp_path, state, key, value, expected):
    state["config"][key] = value
    _refused(tmp_path, state, expected)


# ----------------------------------------------------------------------------- files


def test_a_truncated_checkpoint_is_refused_by_name(tmp_path):
    data = shipped_checkpoint().read_bytes()
    path = tmp_path / "bad.pt"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"bad\.pt: not a readable checkpoint \(not a "
                                              r"torch file, or truncated"):
        DQNAgents.load(path)


def test_an_empty_file_and_a_folder_are_refused_by_name(tmp_path):
    (tmp_path / "bad.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"bad\.pt: not a readable checkpoint"):
        DQNAgents.load(tmp_path / "bad.pt")
    (tmp_path / "run.pt").mkdir()
    with pytest.raises(CheckpointError, match=r"run\.pt: cannot read: is a directory"):
        DQNAgents.load(tmp_path / "run.pt")


def test_a_pickle_with_objects_is_refused_without_running_them(tmp_path):
    import pickle

    path = tmp_path / "bad.pt"
    torch.save({"format": "hmrcs-rlts-checkpoint", "hook": pickle.PicklingError}, path)
    with pytest.raises(CheckpointError, match=r"bad\.pt: not a readable checkpoint \(it holds "
                                              r"objects other than tensors and plain data"):
        DQNAgents.load(path)


def test_a_torch_file_that_is_not_a_table_is_refused(tmp_path):
    _refused(tmp_path, torch.zeros(3), r"format: not an hmrcs-rlts-checkpoint file")
