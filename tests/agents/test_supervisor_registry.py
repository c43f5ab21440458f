"""The supervisor protocol and registry: names, ``module:factory``, real entry points, the
per-step form derived from the batched one, and the errors a careless name gets."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
from helpers.cli import run

from hmrcs_marl.agents.base import ArraySupervisor, BatchedSupervisor, Supervisor, robot_index
from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.agents.registry import (
    make_supervisor,
    supervisor_inputs,
    supervisor_kind,
    supervisor_usage,
)
from hmrcs_marl.config import load_scenario
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.eval.runner import evaluate

SCENARIO = load_scenario("paper_sim")

MODULE = textwrap.dedent('''
    import numpy as np
    from hmrcs_marl.agents.base import ArraySupervisor

    class Constant(ArraySupervisor):
        """Every robot gets order `order`; counts its calls."""
        def __init__(self, order):
            self.order, self.calls, self.resets = order, 0, 0
        def reset_worlds(self, worlds):
            self.resets += 1
        def act_worlds(self, observations, infos):
            self.calls += 1
            return np.full(observations.shape[:2], self.order)

    def make(scenario, env, argument):
        assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
        return Constant(int(argument or 0))

    def not_a_supervisor(scenario, env, argument):
        return 42
''')


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """A module ``hmrcs_test_plugin`` on sys.path, registered as the supervisor ``constant``
    by a real installed distribution's entry point (a dist-info folder)."""
    (tmp_path / "hmrcs_test_plugin.py").write_text(MODULE)
    info = tmp_path / "hmrcs_test_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: hmrcs-test-plugin\n"
                                   "Version: 0.1\n")
    (info / "entry_points.txt").write_text("[hmrcs_marl.supervisors]\n"
                                           "constant = hmrcs_test_plugin:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path


def test_the_builtin_names_make_the_package_s_supervisors():
    assert isinstance(make_supervisor("fsa", SCENARIO), FSASupervisor)
    for name in ("rlts", "ppo"):
        sup = make_supervisor(name, SCENARIO)
        assert isinstance(sup, Supervisor) and isinstance(sup, BatchedSupervisor)
    fsa = FSASupervisor(SCENARIO)
    assert make_supervisor(fsa, SCENARIO) is fsa  # an object is used as it is


def test_module_factory_names_a_factory_and_its_argument(plugin):
    sup = make_supervisor("hmrcs_test_plugin:make:2", SCENARIO)
    assert sup.order == 2
    result = evaluate("paper_sim", sup, seeds=[0], max_cycles=30)
    assert sup.calls == 30 and sup.resets == 1
    assert result["summary"]["switches"] == 0  # order 2 throughout: no change of mode


def test_an_installed_entry_point_is_a_supervisor_name_for_every_command(plugin):
    assert "constant" in supervisor_usage()
    kind, argument = supervisor_kind("constant:1")
    assert argument == "1"
    code, out, err = run("eval", "--supervisor", "constant:1", "--seeds", "0", "--json")
    assert code == 0, err
    assert json.loads(out)["supervisor"] == "constant:1"


@pytest.mark.parametrize("name, said", [
    ("qlearn", "unknown 'qlearn' (expected one of fsa | rlts[:CHECKPOINT]"),
    ("fsa:x", "'fsa' takes no argument"),
    ("benchmarl", "expected an experiment folder"),
    ("sb3:", "expected a model's .zip after 'sb3:'"),
    ("no_such_module_hmrcs:make", "no module 'no_such_module_hmrcs'"),
    ("hmrcs_test_plugin:nothing", "module 'hmrcs_test_plugin' has no factory 'nothing'"),
    ("hmrcs_test_plugin:not_a_supervisor", "returned a int, which has no reset()"),
    ("sb3:missing.zip", "sb3:missing.zip: no such file"),
    ("torchrl:missing.pt", "torchrl:missing.pt: no such file"),
    ("benchmarl:missing", "expected a BenchMARL experiment folder"),
    ("rllib:missing", "no learner_group/learner/rl_module in it"),
])
def test_a_careless_supervisor_name_is_one_clear_error(plugin, name, said):
    with pytest.raises((ValueError, TypeError)) as err:
        make_supervisor(name, SCENARIO)
    assert said in str(err.value)
    code, _, stderr = run("eval", "--supervisor", name, "--seeds", "0")
    assert code == 2 and said in stderr and stderr.count("\n") == 1


def test_an_object_without_the_protocol_is_refused():
    with pytest.raises(TypeError, match="reset\\(\\) and act\\(observations, infos\\)"):
        make_supervisor(object(), SCENARIO)


def test_the_files_a_supervisor_reads_are_inputs():
    assert supervisor_inputs("sb3:m.zip")[0].name == "m.zip"
    assert supervisor_inputs("benchmarl:runs/x")[0].name == "x"
    assert supervisor_inputs("fsa") == [] and supervisor_inputs("rlts") == []
    assert supervisor_inputs("hmrcs_test_plugin:make:arg") == []  # (a factory's own affair)


class FSAOverArrays(ArraySupervisor):
    """The FSA through the batched protocol only: act/reset come from ArraySupervisor."""

    def __init__(self, scenario=SCENARIO):
        self.fsa = FSASupervisor(scenario)

    def reset_worlds(self, worlds):
        self.fsa.reset_worlds(worlds)

    def act_worlds(self, observations, infos):
        return self.fsa.act_worlds(observations, infos)


def test_the_per_step_protocol_derived_from_the_batched_one_runs_the_same_episodes():
    """ArraySupervisor's dict ↔ array conversion: robots at their rows, every numeric info;
    the FSA over arrays gives the FSA's own episodes, metric for metric."""
    seeds = [0, 3]
    direct = evaluate("paper_experiment", "fsa", seeds=seeds)
    derived = evaluate("paper_experiment", FSAOverArrays(load_scenario("paper_experiment")),
                       seeds=seeds)
    assert derived["episodes"] == direct["episodes"]
    assert direct["summary"]["switches"] > 0  # (the FSA switched: the orders were read)


def test_the_batched_protocol_runs_on_the_vector_env():
    """act_worlds on the vector env's infos: the FSA's orders per world equal its per-step
    orders in hmrcs_v0 for the same seed (world w with seed w)."""
    from hmrcs_marl.envs import hmrcs_v0

    venv = HMRCSVectorEnv(2, "paper_sim", max_cycles=60, auto_reset=False)
    batched = FSASupervisor(SCENARIO)
    obs, infos = venv.reset(seed=[5, 6])
    orders = []
    for _ in range(60):
        a = batched.act_worlds(obs, infos)
        orders.append(a)
        obs, _, _, _, infos = venv.step(a)
    for w, seed in enumerate([5, 6]):
        env = hmrcs_v0.parallel_env(max_cycles=60)
        sup = FSASupervisor(SCENARIO)
        sup.reset()
        o, i = env.reset(seed=seed)
        for t in range(60):
            act = sup.act(o, i)
            assert [act[a] for a in sorted(act, key=robot_index)] == orders[t][w].tolist()
            o, _, _, _, i = env.step(act)


def test_robot_index_refuses_other_names():
    assert robot_index("robot_12") == 12
    with pytest.raises(ValueError, match="expected a name robot_<index>"):
        robot_index("agent_0")
    sup = FSAOverArrays()
    sup.reset()
    assert sup.act({}, {}) == {}
    with pytest.raises(ValueError, match="robot_<index>"):
        sup.act({"pilot": np.zeros(21)}, {"pilot": {}})


def test_the_per_step_path_stacks_only_the_infos_a_supervisor_reads():
    seen = []

    class Reads(ArraySupervisor):
        def __init__(self, keys):
            self.info_keys = keys

        def act_worlds(self, observations, infos):
            seen.append(sorted(infos))
            return np.zeros(observations.shape[:2], dtype=np.int64)

    evaluate("paper_sim", Reads(()), seeds=[0], max_cycles=3)
    evaluate("paper_sim", Reads(("collided",)), seeds=[0], max_cycles=3)
    evaluate("paper_sim", Reads(None), seeds=[0], max_cycles=3)
    assert seen[:3] == [[]] * 3 and seen[3:6] == [["collided"]] * 3
    assert {"collided", "estimated_position", "nearest_detected_obstacle"} <= set(seen[6])
