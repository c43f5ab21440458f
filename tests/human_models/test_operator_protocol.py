"""A third-party human model written only from the README's protocol text (``name``,
``reset(scenario, num_worlds, num_robots, seeds)``, ``step(situation) -> OperatorCommand``, no
``reset_worlds``, not a HumanModel) runs everywhere a built-in model runs."""

import textwrap

import numpy as np
import pytest

from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.human_models import SharedOperator

MINIMAL = textwrap.dedent('''
    import numpy as np

    from hmrcs_marl.human_models.base import DECIDING, HUMAN, IDLE, OperatorCommand


    class Minimal:
        """Takes a robot in distress over with probability 1/2 a step, drives it along its
        motion task for 40 steps, then hands back."""

        name = "minimal"

        def reset(self, scenario, num_worlds, num_robots, seeds):
            self.rngs = [np.random.default_rng(s) for s in seeds]  # world w: seeds[w] only
            self.driven = np.zeros((num_worlds, num_robots), dtype=int)

        def step(self, situation):
            R = situation.in_distress.shape[1]
            coin = np.stack([g.random(R) for g in self.rngs]) < 0.5  # [W, R]
            asked = situation.in_distress
            drive = asked & (self.driven < 40) & (coin | situation.under_control)
            self.driven = np.where(drive, self.driven + 1, np.where(asked, self.driven, 0))
            status = np.where(drive, HUMAN, np.where(asked, DECIDING, IDLE)).astype(np.int8)
            return OperatorCommand(status, situation.desired_position.copy(),
                                   situation.desired_velocity.copy())
''')
_ns: dict = {}
exec(MINIMAL, _ns)
Minimal = _ns["Minimal"]


def _random_vector_run(venv, seeds, steps, rng_seed=0):
    rng = np.random.default_rng(rng_seed)
    obs, infos = venv.reset(seed=seeds)
    out, finals, interventions = [], 0, 0
    for _ in range(steps):
        acts = rng.integers(0, venv.single_action_space.n, (venv.num_worlds, venv.num_robots))
        obs, rew, term, trunc, infos = venv.step(acts)
        finals += int(infos["_final"].sum())
        interventions += int((infos["intervention"] == 2).sum())
        out.append((obs, rew))
    return out, finals, interventions


def test_single_env_full_episode():
    env = hmrcs_v0.parallel_env(human=Minimal())
    fsa = FSASupervisor(env.scenario)
    obs, infos = env.reset(seed=0)
    while env.agents:
        obs, _, _, _, infos = env.step(fsa.act(obs, infos))
    assert env.engine.world.step_count[0] == env.scenario.num_steps
    assert sum(m["interventions"] for m in env.episode_metrics().values()) > 0


def test_vector_env_auto_reset_over_several_episodes_is_per_world():
    # world 1 of three runs its episodes as a one-world env with the same root seed does:
    # auto-reset (reset_worlds) gave it draws from its own seed only
    steps = 130
    three = HMRCSVectorEnv(3, human=Minimal(), max_cycles=40)
    one = HMRCSVectorEnv(1, human=Minimal(), max_cycles=40)
    rng = np.random.default_rng(1)
    acts = rng.integers(0, 3, (steps, 3, 3))
    three.reset(seed=[5, 6, 7])
    one.reset(seed=[6])
    taken = 0
    for k in range(steps):
        obs3, rew3, *_, info3 = three.step(acts[k])
        obs1, rew1, *_, info1 = one.step(acts[k, 1:2])
        np.testing.assert_array_equal(obs3[1], obs1[0])
        np.testing.assert_array_equal(rew3[1], rew1[0])
        taken += int((info3["intervention"] == 2).sum())
    assert taken > 0  # the model did drive, in more than one episode (3 auto-resets)


def test_shared_operator_in_the_vector_env():
    venv = HMRCSVectorEnv(2, human=SharedOperator(Minimal()), max_cycles=40)
    _, finals, interventions = _random_vector_run(venv, 3, 130)
    assert finals == 2 * 3 and interventions > 0


def test_knowledge_base_wrapper(tmp_path):
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent

    # 5 LSTM epochs instead of the paper's 200: the model hands back after 40 steps, so it
    # makes many short interventions, each memorized and trained on
    kb = KnowledgeBaseAgent(Minimal(), store=tmp_path / "kb.sqlite", config={"epochs": 5})
    env = hmrcs_v0.parallel_env(human=kb, max_cycles=400)
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        env.reset(seed=seed)
        while env.agents:
            env.step({a: int(rng.integers(0, 3)) for a in env.agents})
    assert sum(m["interventions"] for m in env.episode_metrics().values()) > 0
    kb.close()


def test_knowledge_base_wrapper_in_the_vector_env_with_auto_reset(tmp_path):
    # the knowledge base resets the worlds one by one on auto-reset: the model it wraps needs
    # no reset_worlds of its own (it runs as one copy per world)
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent

    kb = KnowledgeBaseAgent(Minimal(), store=tmp_path / "kb.sqlite", learn=False)
    venv = HMRCSVectorEnv(2, human=kb, max_cycles=40)
    _, finals, interventions = _random_vector_run(venv, 3, 130)
    assert finals == 2 * 3 and interventions > 0
    kb.close()


def test_training_with_a_registered_third_party_model(tmp_path, monkeypatch):
    import importlib.metadata as md

    from hmrcs_marl.agents.dqn import DQNConfig
    from hmrcs_marl.agents.train import TrainConfig, train

    (tmp_path / "minimal_human.py").write_text(MINIMAL)
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = md.EntryPoint(name="minimal", value="minimal_human:Minimal",
                       group="hmrcs_marl.human_models")
    real = md.entry_points
    monkeypatch.setattr(md, "entry_points",
                        lambda **kw: [ep] if kw.get("group") == ep.group else real(**kw))
    cfg = TrainConfig(human="minimal", num_worlds=2, total_steps=60, max_cycles=25,
                      checkpoint_every=30, eval_every=60, eval_seeds=(0,),
                      dqn=DQNConfig(hidden_dims=(16, 16), learning_starts=8, batch_size=8))
    agents = train(cfg, tmp_path / "run", progress=False)  # 2 auto-resets per world
    assert agents.stats.env_steps == 60


def test_a_model_that_cannot_be_copied_per_world_is_named():
    class Uncopyable(Minimal):
        def __deepcopy__(self, memo):
            raise TypeError("no copies")

    venv = HMRCSVectorEnv(2, human=Uncopyable(), max_cycles=40)
    with pytest.raises(TypeError, match="'minimal'.*reset_worlds"):
        venv.reset(seed=0)
