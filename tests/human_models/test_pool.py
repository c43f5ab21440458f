"""The operator pool: k = 1 with FIFO is the shared operator bit for bit; k operators attend
to at most k robots at once; the allocation policies; the minimum intervention time; the fleet
metrics."""

import numpy as np
import pytest
from helpers import ROOT

from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.human_models import HUMAN, MEMORY, SharedOperator
from hmrcs_marl.human_models.pool import (
    FLEET_METRICS,
    MostUrgent,
    OperatorPool,
    make_policy,
)


def _run(human, worlds=2, steps=900, seed=3, orders=1):
    """Step the vector env with fixed orders (OT first: the human takes robots over at the
    traps); the positions, statuses and queue flags of every step."""
    env = HMRCSVectorEnv(worlds, human=human, max_cycles=steps + 1)  # no auto-reset
    env.reset(seed=seed)
    out = []
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(np.full((worlds, 3), orders))
        out.append((obs.copy(), rew.copy(), info["intervention"].copy(),
                    info.get("queued", np.zeros(1)).copy()))
    return env, out


@pytest.mark.parametrize("model", ["ddm", "scripted"])
def test_one_operator_fifo_is_the_shared_operator_bit_for_bit(model):
    """SharedOperator is the pool with one person; its trajectories before it became one are
    pinned by tests/test_step_bit_for_bit.py (``random/shared``); here the pool built by hand
    equals it step for step, and the operator does drive."""
    assert isinstance(SharedOperator(model), OperatorPool)
    _, shared = _run(SharedOperator(model))
    _, pool = _run(OperatorPool(1, model, "fifo"))
    for a, b in zip(shared, pool):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    assert any(step[2].max() >= HUMAN for step in pool)


def test_k_operators_attend_at_most_k_robots_and_more_operators_queue_less():
    """OT first for every robot: the scripted human takes robot_1 over for a long stretch and
    robots 0 and 2 briefly; with one operator a robot waits, with two none does."""
    idle = {}
    for k in (1, 2, 3):
        pool = OperatorPool(k, "scripted")
        env, steps = _run(pool, worlds=1, steps=1500)
        codes = np.stack([s[2][0] for s in steps])  # [T, R]
        assert ((codes == HUMAN) | (codes == MEMORY)).sum(axis=-1).max() <= k
        idle[k] = pool.fleet_metrics()
    assert idle[1]["robot_idle_s"] > 0 and idle[1]["queue_length_max"] == 1
    assert idle[2]["robot_idle_s"] == idle[3]["robot_idle_s"] == 0
    assert idle[1]["operator_idle_s"] < idle[2]["operator_idle_s"] < idle[3]["operator_idle_s"]


def test_minimum_intervention_time_keeps_the_operator_busy():
    plain = OperatorPool(1, "scripted")
    slow = OperatorPool(1, "scripted", min_intervention_s=20.0)
    _run(plain, worlds=1, steps=1500)
    _run(slow, worlds=1, steps=1500)
    # held 20 s after each take-over: the others wait longer, and the operator is free less
    p, s = plain.fleet_metrics(), slow.fleet_metrics()
    assert s["robot_idle_s"] > p["robot_idle_s"] and s["queue_length_max"] == 2
    assert s["operator_idle_s"] < p["operator_idle_s"]


def test_fleet_metrics_are_counted_and_reset():
    pool = OperatorPool(1, "scripted")
    env, steps = _run(pool, worlds=2, steps=1500)
    m = pool.fleet_metrics(0)
    assert set(m) == set(FLEET_METRICS)
    codes = np.stack([s[2][0] for s in steps])
    assert m["human_actions"] == ((codes == HUMAN) | (codes == MEMORY)).sum() > 0
    queued = np.stack([s[3][0] for s in steps])
    assert m["robot_idle_s"] == pytest.approx(queued.sum() * env.scenario.dt)
    assert m["queue_length_max"] == queued.sum(axis=-1).max() >= 1
    assert m["queue_length_mean"] == pytest.approx(queued.sum(axis=-1).mean())
    assert m["operator_switches"] >= 1 and m["constraint_violations"] > 0
    env.reset(seed=4)
    assert all(v == 0 for v in pool.fleet_metrics(0).values())


def test_policies_rank_as_documented():
    class S:  # a situation with two robots in view of obstacles, one inside d_safe
        obstacle_visible = np.ones((1, 3, 1), dtype=bool)
        obstacle_distance = np.array([[[2.0], [0.1], [0.5]]])
        potential = np.array([[0.0, 0.0, 5.0]])
        alive = np.ones((1, 3), dtype=bool)
        nearest_visible_obstacle = None  # (computed from the two arrays above)

    class Sc:
        class safety:
            d_safe = 0.3

    p = MostUrgent()
    p.reset(Sc, 1, 3, [np.random.SeedSequence(0)])
    keys = p.rank(S, np.array([[0.0, 1.0, 2.0]]))
    order = np.lexsort(tuple(reversed(keys)), axis=-1)[0]
    assert order.tolist() == [1, 2, 0]  # the breach, then the least margin, then the rest
    with pytest.raises(ValueError, match="policy: unknown 'lifo'.*fifo, random, most_urgent"):
        make_policy("lifo")
    with pytest.raises(ValueError, match="k: expected a positive integer"):
        OperatorPool(0)
    with pytest.raises(ValueError, match="min_intervention_s: expected a number >= 0"):
        OperatorPool(1, min_intervention_s=-1)


@pytest.mark.parametrize("policy", ["random", "most_urgent"])
def test_every_policy_is_deterministic_per_seed(policy):
    _, a = _run(OperatorPool(1, "ddm", policy), worlds=2, steps=700)
    _, b = _run(OperatorPool(1, "ddm", policy), worlds=2, steps=700)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0], y[0])


def test_a_sweep_varies_the_number_of_operators_and_stores_the_fleet_metrics(tmp_path):
    """``"operators.count"`` is a grid key like any scenario field; every episode row holds
    the pool's fleet metrics: with the FSA only robot_1 needs help (its first trap, within
    40 s), so three people help as much as one, and the two more idle the whole 40 s."""
    import json
    import sqlite3

    from hmrcs_marl.eval.sweep.backends import run_sweep
    from hmrcs_marl.eval.sweep.spec import load_sweep

    spec = tmp_path / "ops.toml"
    spec.write_text('[sweep]\nname = "ops"\nseeds = "0"\nhuman = ["scripted"]\n'
                    'scenario = "paper_sim"\n[sweep.grid]\n"operators.count" = [1, 3]\n'
                    '"scenario.horizon" = [40.0]\n')
    run_sweep(load_sweep(spec), tmp_path / "out", backend="serial", progress=False)
    db = sqlite3.connect(tmp_path / "out" / "results.sqlite")
    rows = db.execute("SELECT c.params, e.fleet FROM episodes e JOIN cells c USING (cell_id)"
                      ).fetchall()
    fleet = {json.loads(p)["operators.count"]: json.loads(f) for p, f in rows}
    assert set(fleet) == {1, 3}
    one, three = fleet[1], fleet[3]
    assert one["human_actions"] == three["human_actions"] > 0
    assert three["operator_idle_s"] == pytest.approx(one["operator_idle_s"] + 2 * 40.0)
    assert one["return_on_human_effort"] == one["task_successes"] / one["human_actions"]


def test_the_doc_page_lists_every_fleet_metric_and_policy():

    from hmrcs_marl.human_models.pool import ALLOCATION_POLICIES

    text = (ROOT / "docs" / "fleet.md").read_text("utf-8")
    for name in [*FLEET_METRICS, "task_successes", "return_on_human_effort",
                 *ALLOCATION_POLICIES]:
        assert f"`{name}`" in text, name


def test_most_urgent_ranks_the_least_sure_after_the_breaches():
    """C.U.R.: constraint, then the supervisor's uncertainty, then risk."""

    class S:  # robot 1 breaches d_safe; robot 2 is the least sure of the others
        obstacle_visible = np.ones((1, 3, 1), dtype=bool)
        obstacle_distance = np.array([[[0.5], [0.1], [2.0]]])
        potential = np.zeros((1, 3))
        alive = np.ones((1, 3), dtype=bool)
        nearest_visible_obstacle = None

    class Sc:
        class safety:
            d_safe = 0.3

    p = MostUrgent(uncertainty=lambda s: np.array([[0.1, 0.0, 0.9]]))
    p.reset(Sc, 1, 3, [np.random.SeedSequence(0)])
    keys = p.rank(S, np.zeros((1, 3)))
    assert np.lexsort(tuple(reversed(keys)), axis=-1).tolist() == [[1, 2, 0]]
    # without it, the margin decides among the others
    plain = MostUrgent()
    plain.reset(Sc, 1, 3, [np.random.SeedSequence(0)])
    assert np.lexsort(tuple(reversed(plain.rank(S, np.zeros((1, 3))))), axis=-1).tolist() == [
        [1, 0, 2]]
    bad = MostUrgent(uncertainty=lambda s: np.zeros(3))
    bad.reset(Sc, 1, 3, [np.random.SeedSequence(0)])
    with pytest.raises(ValueError, match=r"uncertainty: expected shape \(1, 3\)"):
        bad.rank(S, np.zeros((1, 3)))


def test_a_dqn_supervisors_q_gap_drives_the_pool():
    from hmrcs_marl.agents.dqn import DQNAgents
    from hmrcs_marl.envs.vector import HMRCSVectorEnv
    from hmrcs_marl.human_models.pool import find_pool, q_gap_uncertainty

    policy = MostUrgent()  # (its uncertainty needs the env, made with the pool)
    env = HMRCSVectorEnv(2, scenario="paper_sim", max_cycles=800, auto_reset=False,
                         human=OperatorPool(1, "scripted", policy))
    dqn = DQNAgents(env.single_observation_space.shape[0], env.single_action_space.n, 3, seed=0)
    gap_of = q_gap_uncertainty(dqn, env)
    calls = []
    policy.uncertainty = lambda s: calls.append(1) or gap_of(s)
    obs, _ = env.reset(seed=0)
    gap = gap_of(None)
    assert gap.shape == (2, 3) and (gap <= 0).all() and (gap < 0).any()
    for _ in range(800):
        obs, *_ = env.step(dqn.act_batch(obs))
    assert calls  # the pool ranked by it
    assert find_pool(env.engine.operator).fleet_metrics(0)["human_actions"] > 0
