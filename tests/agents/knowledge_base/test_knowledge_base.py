"""The knowledge base: LSTM (Table 1), situation keys, reloads, and the paper's Table 2 result."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent, KnowledgeBaseConfig
from hmrcs_marl.agents.knowledge_base.lstm import PeepholeBiLSTM, train_lstm
from hmrcs_marl.agents.knowledge_base.situation import (
    MemoryIndex,
    from_frame,
    situation_frame,
    situation_key,
    to_frame,
)
from hmrcs_marl.agents.knowledge_base.store import KnowledgeBaseStore, Memory
from hmrcs_marl.config import load_scenario
from hmrcs_marl.eval.runner import evaluate
from hmrcs_marl.human_models import Situation, make_human
from hmrcs_marl.world import potential_field

SC = load_scenario("paper_sim")


# ---------------------------------------------------------------------- LSTM (Table 1)
def test_config_defaults_are_table_1_and_unknown_keys_are_rejected():
    cfg = KnowledgeBaseConfig()
    assert (cfg.window, cfg.hidden_units, cfg.learning_rate, cfg.drop_period,
            cfg.drop_factor, cfg.epochs) == (6, 100, 1e-3, 125, 0.2, 200)
    with pytest.raises(ValueError, match="unknown key.*windw"):
        KnowledgeBaseConfig.from_dict({"windw": 6})
    with pytest.raises(ValueError, match="hidden_units must be an integer"):
        KnowledgeBaseConfig(hidden_units=100.5)
    with pytest.raises(ValueError, match="epochs must be > 0"):
        KnowledgeBaseConfig(epochs=0)


def test_lstm_shapes_follow_table_1():
    model = PeepholeBiLSTM(100, generator=torch.Generator().manual_seed(0))
    assert tuple(model.weight_input.shape) == (2, 5, 400)  # 2 directions, Γ has 5, 4 gates
    assert tuple(model.weight_hidden.shape) == (2, 100, 400)
    assert tuple(model.peephole.shape) == (2, 1, 300)  # θ_c for the φ, f, ϰ gates
    assert (model.output.in_features, model.output.out_features) == (200, 2)
    assert model(torch.zeros(7, 6, 5)).shape == (7, 2)


def test_without_peepholes_each_direction_equals_torch_lstm():
    """Eq 11-15 with θ_c = 0 is the standard LSTM: compare with torch.nn.LSTM."""
    H = 16
    model = PeepholeBiLSTM(H, generator=torch.Generator().manual_seed(1))
    ref = torch.nn.LSTM(5, H, batch_first=True, bidirectional=True)
    with torch.no_grad():
        model.peephole.zero_()
        for d, sfx in enumerate(("", "_reverse")):
            getattr(ref, f"weight_ih_l0{sfx}").copy_(model.weight_input[d].T)
            getattr(ref, f"weight_hh_l0{sfx}").copy_(model.weight_hidden[d].T)
            getattr(ref, f"bias_ih_l0{sfx}").copy_(model.bias[d, 0])
            getattr(ref, f"bias_hh_l0{sfx}").zero_()
        x = torch.randn(4, 6, 5, generator=torch.Generator().manual_seed(2))
        _, (h_n, _) = ref(x)
        torch.testing.assert_close(model.hidden(x), h_n, rtol=1e-5, atol=1e-6)


def test_numpy_forward_equals_the_torch_forward():
    from hmrcs_marl.agents.knowledge_base.lstm import numpy_forward

    g = torch.Generator().manual_seed(3)
    model = PeepholeBiLSTM(100, generator=g)
    x, y = torch.randn(40, 6, 5, generator=g), torch.randn(40, 2, generator=g)
    train_lstm(model, x, y, g, epochs=3)  # non-trivial normalisation and weights
    with torch.no_grad():
        want = model(x).double().numpy()
    got = numpy_forward(model.numpy_weights(), x.double().numpy())
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    # the compiled kernel treats each window alone: one window gives its batch row bit for bit
    one = numpy_forward(model.numpy_weights(), x[7:8].double().numpy())
    assert np.array_equal(one, got[7:8])


def test_peepholes_change_the_output():
    model = PeepholeBiLSTM(16, generator=torch.Generator().manual_seed(1))
    x = torch.randn(4, 6, 5, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        a = model.hidden(x)
        model.peephole.zero_()
        assert not torch.allclose(a, model.hidden(x))


def test_learning_rate_drops_by_0_2_every_125_epochs_and_loss_falls():
    g = torch.Generator().manual_seed(0)
    model = PeepholeBiLSTM(8, generator=g)
    x = torch.randn(32, 6, 5, generator=g)
    y = x[:, -1, 2:4] * 0.5 + 0.1  # the next control follows the last velocity
    losses, rates = train_lstm(model, x, y, g, epochs=260)
    assert rates[0] == pytest.approx(1e-3) and rates[124] == pytest.approx(1e-3)
    assert rates[125] == pytest.approx(2e-4) and rates[249] == pytest.approx(2e-4)
    assert rates[250] == pytest.approx(4e-5)
    assert losses[-1] < 0.5 * losses[0]


# ---------------------------------------------------------------------- situation keys
def _situation(robot, direction, obstacles, error_along=2.0, path_offset=-0.53) -> Situation:
    """One robot at ``robot`` moving along ``direction`` among ``obstacles`` (all detected),
    its motion task's path ``path_offset`` to its left (paper_sim's first trap: robot_1
    stalls 0.53 m left of its path)."""
    robot = np.asarray(robot, float)
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    left = np.array([-u[1], u[0]])
    obs = np.asarray(obstacles, float).reshape(-1, 2)
    d = np.linalg.norm(obs - robot, axis=-1)[None, None]  # [1, 1, O]
    visible = d <= SC.sensing.sensor_range
    return Situation(
        time=np.zeros(1), dt=SC.dt, position=robot[None, None], velocity=np.zeros((1, 1, 2)),
        desired_position=(robot + error_along * u + path_offset * left)[None, None],
        desired_velocity=(0.29 * u)[None, None], decision_information=np.full((1, 1), 2.0),
        in_distress=np.ones((1, 1), bool), help_requested=np.ones((1, 1), bool),
        under_control=np.zeros((1, 1), bool), obstacle_positions=obs,
        obstacle_visible=visible, obstacle_distance=d,
        potential=potential_field(np.where(visible, d, np.inf), SC.potential.gain,
                                  SC.potential.influence_radius),
        alive=np.ones((1, 1), bool))


def _key(s: Situation):
    cfg = KnowledgeBaseConfig()
    obstacles, in_key = situation_key(s, situation_frame(s), cfg.behind,
                                      SC.safety.d_safe + cfg.corridor_margin)
    return obstacles[0, 0][in_key[0, 0]], float(s.potential[0, 0])


def _rotate(p, angle, about=(0.0, 0.0)):
    c, s_ = math.cos(angle), math.sin(angle)
    p = np.asarray(p, float) - about
    return np.stack([c * p[..., 0] - s_ * p[..., 1], s_ * p[..., 0] + c * p[..., 1]], -1) + about


def _trap(gap=3.0, centre=(8.8, 7.7)):
    """The paper's first trap: two obstacles ``gap`` apart across the way (robot_1 at the
    stall point, moving along (0.25, 0.15))."""
    c = np.asarray(centre)
    return [c + (0, -gap / 2), c + (0, gap / 2)]


def _flank(side: int) -> np.ndarray:
    """An obstacle beside the stalled robot, 2.1 m to the ``side`` of its path."""
    u = np.asarray(DIRECTION) / np.linalg.norm(DIRECTION)
    left = np.array([-u[1], u[0]])
    return np.asarray(STALL) + 0.2 * u + (-0.53 + side * 2.1) * left


def _index_of(s: Situation) -> MemoryIndex:
    obstacles, potential = _key(s)
    z = np.zeros((1, 2))
    mem = Memory(robot="robot_1", scenario="paper_sim", episode=0, time_s=20.0,
                 onset_to_takeover_s=8.0, duration_s=0.05, dt=0.05, handback="trap_cleared",
                 origin=np.zeros(2), heading=np.array([1.0, 0.0]), key_obstacles=obstacles,
                 key_error=np.zeros(2), key_potential=potential, gamma=np.zeros((6, 5)), control=z,
                 reference_position=z, reference_velocity=z, path=z, envelope_obstacles=z,
                 max_tracking_error=4.0, confidence=1.0, id=1)
    return MemoryIndex([mem])


STALL = (7.8, 7.7)
DIRECTION = (0.25, 0.15)


@pytest.mark.parametrize("shift,angle", [((12.2, 7.3), 0.0), ((-30.0, 4.0), 1.27),
                                         ((5.0, -9.0), -2.5)])
def test_the_same_trap_translated_and_rotated_matches(shift, angle):
    index = _index_of(_situation(STALL, DIRECTION, _trap()))
    moved = [_rotate(o, angle, STALL) + shift for o in _trap()]
    s = _situation(_rotate(STALL, angle, STALL) + shift, _rotate(DIRECTION, angle), moved)
    row, dist, conf = index.match(*_key(s), KnowledgeBaseConfig())
    assert row == 0 and dist < 1e-6 and conf == 1.0


@pytest.mark.parametrize("case", ["wide_gap", "single", "three", "shifted_sideways",
                                  "three_behind_is_the_same", "a_bit_off_is_the_same",
                                  "flanked_is_the_same"])
def test_a_different_situation_does_not_match(case):
    index = _index_of(_situation(STALL, DIRECTION, _trap()))
    obstacles = {
        "wide_gap": _trap(gap=3.7),  # > 2 d_safe = 3.6 m: passable
        "single": _trap()[:1],
        "three": [*_trap(), (9.6, 7.0)],
        "three_behind_is_the_same": [*_trap(), (6.0, 7.0)],  # behind: not in the key
        "a_bit_off_is_the_same": [o + (0.3, 0.4) for o in _trap()],  # robot 0.5 m off
        "shifted_sideways": [o + (0.0, 1.2) for o in _trap()],  # robot not at the gap
        # two more 2.1 m either side of the path, beside the robot (paper_experiment's o1,
        # o5): the path passes them beyond d_safe, they are not in the key
        "flanked_is_the_same": [*_trap(), *(_flank(s) for s in (-1, 1))],
    }[case]
    row, dist, _ = index.match(*_key(_situation(STALL, DIRECTION, obstacles)),
                               KnowledgeBaseConfig())
    if case.endswith("is_the_same"):
        assert row == 0
        return
    assert row == -1
    assert math.isnan(dist) or dist > 1.0


def test_a_memory_without_obstacles_in_its_key_is_kept_but_never_matches():
    far = _situation(STALL, DIRECTION, [(STALL[0] - 2.0, STALL[1])])  # one obstacle, behind
    index = MemoryIndex([*_index_of(far).memories, *_index_of(
        _situation(STALL, DIRECTION, _trap())).memories])
    assert len(index) == 2 and index.count.tolist() == [0, 2]
    assert index.match(*_key(far), KnowledgeBaseConfig())[0] == -1
    assert index.match(*_key(_situation(STALL, DIRECTION, _trap())), KnowledgeBaseConfig())[0] == 1


def test_low_confidence_memory_is_not_reloaded():
    index = _index_of(_situation(STALL, DIRECTION, _trap()))
    index.confidence[:] = 0.2
    row, dist, conf = index.match(*_key(_situation(STALL, DIRECTION, _trap())),
                                  KnowledgeBaseConfig(min_confidence=0.6))
    assert row == -1 and dist == 0.0 and conf == 0.2


def test_interventions_are_labelled_by_situation_and_each_situation_has_its_own_lstm():
    """A memory whose key matches a stored one joins its situation; another trap starts a new
    situation, with its own LSTM: training one leaves the other's weights alone."""
    kb = KnowledgeBaseAgent(make_human("scripted"), config={"epochs": 2})
    trap = _index_of(_situation(STALL, DIRECTION, _trap())).memories[0]
    moved = _index_of(_situation(np.add(STALL, 3.0), DIRECTION,
                                 _trap(centre=(11.8, 10.7)))).memories[0]
    other = _index_of(_situation(STALL, DIRECTION, _trap(gap=1.9))).memories[0]
    labels = []
    for m in (trap, moved, other):
        m.situation = kb.situation_of(m)
        kb.store.add(m)
        kb.index = MemoryIndex([*kb.index.memories, m])
        labels.append(m.situation)
        before = {k: v.detach().clone() for k, v in kb.model(labels[0]).state_dict().items()}
        kb.train(m.situation)
    assert labels == [1, 1, 2]
    assert sorted(kb.store.load_lstms()) == [1, 2]
    after = kb.model(1).state_dict()  # situation 2's training did not touch situation 1
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert not torch.equal(kb.model(1).weight_input, kb.model(2).weight_input)
    assert kb.store.training_situations() == {1: 1, 2: 1, 3: 2}
    kb.close()


def _copy(m: Memory) -> Memory:
    """The same intervention as a rerun records it: equal data, new objects, no id."""
    return dataclasses.replace(m, id=None, confidence=math.nan, fingerprint=None,
                               **{a: getattr(m, a).copy() for a in ("gamma", "control")})


def test_remembering_the_same_intervention_again_is_one_memory(tmp_path):
    m = _index_of(_situation(STALL, DIRECTION, _trap())).memories[0]
    m = dataclasses.replace(m, id=None, confidence=math.nan, gamma=np.random.default_rng(0)
                            .normal(size=(7, 5)), control=np.full((2, 2), 0.3),
                            reference_position=np.zeros((2, 2)),
                            reference_velocity=np.zeros((2, 2)))
    path = tmp_path / "kb.sqlite"
    # what a run killed during its first training leaves: stored, never trained
    with KnowledgeBaseStore(path) as store:
        store.add(_copy(m))
    kb = KnowledgeBaseAgent(make_human("scripted"), store=path, config={"epochs": 2})
    again = _copy(m)
    losses = kb.remember(again)  # the rerun's same intervention: trained now, not stored
    assert len(losses) == 2 and again.id == 1 and kb.store.count() == 1
    assert 0.0 <= again.confidence <= 1.0 and sorted(kb.store.load_lstms()) == [again.situation]
    runs = kb.store.training_losses()
    third = _copy(m)
    assert kb.remember(third) == [] and third.id == 1  # stored and trained: nothing to do
    assert third.confidence == again.confidence and kb.store.training_losses() == runs
    other = _copy(m)
    other.time_s += 1.0  # another take-over time: another intervention
    kb.remember(other)
    assert other.id == 2 and kb.store.count() == 2 and len(kb.index) == 2
    kb.close()


def test_frame_round_trip():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 2))
    h = rng.normal(size=(50, 2))
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    np.testing.assert_allclose(from_frame(to_frame(v, h), h), v, atol=1e-12)
    np.testing.assert_allclose(to_frame(h, h), np.tile([1.0, 0.0], (50, 1)), atol=1e-12)


def test_wrapping_something_that_is_not_an_operator_fails():
    with pytest.raises(TypeError, match="operator protocol"):
        KnowledgeBaseAgent(object())


# ---------------------------------------------------------------------- the Table 2 result
def _robot(result, seed_i, name="robot_1"):
    return result["episodes"][seed_i]["robots"][name]


@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "seed"), [("paper_sim", 0), ("paper_sim", 3)])
def test_fsa_with_memory_one_human_one_reload_then_two_reloads(tmp_path, scenario, seed):
    seed = [seed]
    kb = tmp_path / "kb.sqlite"
    plain = evaluate(scenario, "fsa", "ddm", seed)
    first = evaluate(scenario, "fsa", "ddm", seed, kb=kb)
    r1 = _robot(first, 0)
    assert (r1["interventions"], r1["reloads"], r1["failed_reloads"]) == (1, 1, 0)
    assert first["summary"]["collisions"] == 0
    assert first["summary"]["waiting_s"] < plain["summary"]["waiting_s"]
    events = [e["event"] for e in first["episodes"][0]["knowledge_base"]
              if e["robot"] == "robot_1"]
    assert events.index("memorized") < events.index("reload")
    with KnowledgeBaseStore(kb, readonly=True) as store:
        assert store.count() == 1 and len(store.training_losses()[1]) == 200
    second = evaluate(scenario, "fsa", "ddm", seed, kb=kb)
    r1 = _robot(second, 0)
    assert (r1["interventions"], r1["reloads"], r1["failed_reloads"]) == (0, 2, 0)
    assert second["summary"]["collisions"] == 0
    assert second["summary"]["waiting_s"] < first["summary"]["waiting_s"]


@pytest.mark.slow
def test_paper_experiment_with_memory_one_human_one_reload_then_two_reloads(tmp_path):
    """paper_experiment (UWB noise, disturbances): robot_1's first trap has o1 and o5 2 m
    beside its path, its second trap nothing there; both keys are the pair across the path,
    so the second trap is reloaded — and the robot gets through it without a failure. On the
    second run both traps are reloaded, with robot_1's own situation's LSTM (the file by then
    also holds robot_0's and robot_2's traps)."""
    plain = evaluate("paper_experiment", "fsa", "ddm", [0])
    kb = tmp_path / "kb.sqlite"
    result = evaluate("paper_experiment", "fsa", "ddm", [0], kb=kb)
    r1 = _robot(result, 0)
    assert (r1["interventions"], r1["reloads"], r1["failed_reloads"]) == (1, 1, 0)
    assert _robot(plain, 0)["interventions"] == 2
    assert result["summary"]["collisions"] == 0
    assert result["summary"]["waiting_s"] < plain["summary"]["waiting_s"]
    with KnowledgeBaseStore(kb, readonly=True) as store:
        keys = {m.robot: len(m.key_obstacles) for m in store.memories() if m.time_s < 30}
    assert keys["robot_1"] == 2
    second = evaluate("paper_experiment", "fsa", "ddm", [0], kb=kb)
    r1 = _robot(second, 0)
    assert (r1["interventions"], r1["reloads"], r1["failed_reloads"]) == (0, 2, 0)
    assert second["summary"]["collisions"] == 0
    assert second["summary"]["waiting_s"] < result["summary"]["waiting_s"]


@pytest.mark.slow
def test_a_reload_that_leaves_its_envelope_aborts_to_the_human(tmp_path):
    """A newly detected obstacle beyond the second gap, unseen at the first trap, appears
    during the reload: the knowledge base gives the robot back to the human."""
    centre, u = np.array([21.0, 15.0]), np.array([0.25, 0.15]) / np.hypot(0.25, 0.15)
    extra = centre + 2.8 * u + 0.9 * np.array([-u[1], u[0]])
    sc = SC.replace(obstacles=[*({"position": list(o.position),
                                  "newly_detected": bool(o.newly_detected)}
                                 for o in SC.obstacles),
                               {"position": [float(extra[0]), float(extra[1])],
                                "newly_detected": True}])
    human = KnowledgeBaseAgent(make_human("ddm"), store=tmp_path / "kb.sqlite")
    result = evaluate(sc, "fsa", human, [0])
    r1 = _robot(result, 0)
    assert r1["reloads"] == 1 and r1["failed_reloads"] == 1
    failures = [e for e in result["episodes"][0]["knowledge_base"]
                if e["event"] == "failed_reload"]
    assert failures and "new_obstacle" in failures[0]["reasons"]
    assert r1["interventions"] >= 2  # the human takes the robot after the failed reload
    assert result["summary"]["collisions"] == 0


@pytest.mark.slow
def test_vector_env_worlds_share_the_knowledge_base_across_auto_resets(tmp_path):
    """4 worlds each memorize the first trap; after their auto-reset they reload it."""
    from hmrcs_marl.agents.fsa import FSASupervisor
    from hmrcs_marl.envs.vector import HMRCSVectorEnv

    kb = KnowledgeBaseAgent(make_human("scripted"), store=tmp_path / "kb.sqlite",
                            config={"epochs": 30})
    venv = HMRCSVectorEnv(4, scenario="paper_sim", human=kb, max_cycles=600)
    fsa = FSASupervisor(venv.scenario)
    _, infos = venv.reset(seed=[0, 1, 2, 3])
    reloads_after_reset = np.zeros(4, dtype=int)
    episode = np.zeros(4, dtype=int)
    for _ in range(900):
        acts = fsa.act_batch(infos["estimated_position"], infos["nearest_detected_obstacle"],
                             infos["decision_information"])
        _, _, _, _, infos = venv.step(acts)
        if "_final" in infos:
            episode += infos["_final"]
            fsa.reset_worlds(np.flatnonzero(infos["_final"]))
        reloads_after_reset = np.where(episode == 1, infos["reloads"][:, 1], reloads_after_reset)
        assert not infos["failed_reload"].any()
    assert kb.store.count() == 4  # one memory per world, all of robot_1's first trap
    assert (reloads_after_reset == 1).all()
    kb.close()
