"""Human models: DDM statistics, determinism, record/replay, bad recordings, pluggability."""

import json
import os
import textwrap

import numpy as np
import pytest

from hmrcs_marl.agents.fsa import FSASupervisor
from hmrcs_marl.config import load_scenario
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.eval.runner import evaluate
from hmrcs_marl.human_models import (
    ComposedHuman,
    DDMHuman,
    DDMTrigger,
    DetourControl,
    PerRobotOperators,
    RecordedHuman,
    RecordingError,
    ScriptedHuman,
    SharedOperator,
    make_human,
)
from hmrcs_marl.human_models.ddm import ddm_decision_time, ddm_error_rate, simulate_decisions


# ------------------------------------------------------------------ DDM statistics
@pytest.mark.parametrize(
    ("drift", "noise", "bound"),
    [(1.0, 1.0, 1.0), (0.5, 1.0, 1.5), (0.1, 1.0, 1.0), (0.3, 0.5, 1.0)],  # 0.1: low drift
)
def test_ddm_error_rate_and_decision_time_match_bogacz(drift, noise, bound):
    n, dt = 20_000, 1e-3  # the bridge test removes the crossing bias; dating adds ≤ dt
    rng = np.random.default_rng(int(drift * 1000 + bound * 10))
    upper, t = simulate_decisions(drift, noise, bound, n, dt, rng)
    er, er_theory = 1.0 - upper.mean(), ddm_error_rate(drift, noise, bound)
    se_er = np.sqrt(er_theory * (1 - er_theory) / n)
    assert abs(er - er_theory) < 3 * se_er, (er, er_theory, se_er)
    dt_mean, dt_theory = t.mean() - dt / 2, ddm_decision_time(drift, noise, bound)
    se_t = t.std(ddof=1) / np.sqrt(n)
    assert abs(dt_mean - dt_theory) < 3 * se_t, (dt_mean, dt_theory, se_t)


def test_bridge_correction_keeps_the_error_rate_exact_at_the_env_rate():
    """At the env's Δt = 0.05 s a plain Euler walk would overshoot; the bridge does not."""
    upper, _ = simulate_decisions(1.0, 1.0, 1.0, 20_000, 0.05, np.random.default_rng(3))
    er, theory = 1.0 - upper.mean(), ddm_error_rate(1.0, 1.0, 1.0)
    assert abs(er - theory) < 3 * np.sqrt(theory * (1 - theory) / 20_000)


# ------------------------------------------------------------------ determinism
def _trajectory(human, seed, scenario="paper_sim", steps=700, **kw):
    env = hmrcs_v0.parallel_env(scenario=scenario, human=human, **kw)
    fsa = FSASupervisor(env.scenario)
    obs, infos = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        if not env.agents:
            break
        obs, _, _, _, infos = env.step(fsa.act(obs, infos))
        out.append(env.engine.world.position.copy())
    env.close()
    return np.array(out), env


@pytest.mark.parametrize("human", ["scripted", "ddm"])
def test_seeded_determinism_per_human_model(human):
    a, _ = _trajectory(human, 4)
    b, _ = _trajectory(human, 4)
    np.testing.assert_array_equal(a, b)


def test_ddm_draws_come_from_the_seed():
    waits = set()
    for seed in range(4):
        _, env = _trajectory("ddm", seed, steps=2000)
        waits.add(tuple(env.engine.counters.waits[0][1]))
    assert len(waits) > 1  # different seeds, different decision times


# ------------------------------------------------------------------ record / replay
def test_record_then_replay_is_bit_for_bit(tmp_path):
    path = tmp_path / "run.jsonl"
    recorded = evaluate("paper_sim", "fsa", "ddm", [0, 1], record_humans=path)
    lines = path.read_text().splitlines()
    header = json.loads(lines[0])
    assert header["version"] == 1 and set(header["fields"]) >= {"robot", "onset_to_takeover_s"}
    assert len(lines) == 1 + sum(e["total"]["interventions"] for e in recorded["episodes"])
    replay = make_human(f"recorded:{path}")
    for seed in (0, 1):
        a, _ = _trajectory(DDMHuman(), seed, steps=2000)
        b, env = _trajectory(replay, seed, steps=2000)
        np.testing.assert_array_equal(a, b)
        ep = recorded["episodes"][seed]
        assert env.engine.counters.waits[0][1] == ep["waits"]["robot_1"]


def test_a_recording_that_runs_out_hands_back_and_says_so(tmp_path):
    path = tmp_path / "run.jsonl"
    evaluate("paper_sim", "fsa", "scripted", [0], record_humans=path)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:2]) + "\n")  # keep only robot_1's first intervention
    env = hmrcs_v0.parallel_env(human=f"recorded:{path}")
    fsa = FSASupervisor(env.scenario)
    obs, infos = env.reset(seed=0)
    flagged = False
    while env.agents:
        obs, _, _, _, infos = env.step(fsa.act(obs, infos))
        flagged |= bool(infos.get("robot_1", {}).get("recording_exhausted", False))
    assert flagged
    assert env.episode_metrics()["robot_1"]["interventions"] == 1  # second trap: nobody came


def _good_recording(tmp_path):
    path = tmp_path / "good.jsonl"
    evaluate("paper_sim", "fsa", "scripted", [0], record_humans=path)
    return [json.loads(x) for x in path.read_text().splitlines()]


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda rows: rows[:0], r"empty file"),
        (lambda rows: [{**rows[0], "version": 2}, *rows[1:]], r":1: version: expected 1"),
        (lambda rows: [rows[0], {k: v for k, v in rows[1].items() if k != "handback_s"}],
         r":2: missing field\(s\) handback_s"),
        (lambda rows: [rows[0], {**rows[1], "time_s": "soon"}], r":2: time_s: expected a finite"),
        (lambda rows: [rows[0], {**rows[1], "onset_to_takeover_s": float("nan")}],
         r":2: onset_to_takeover_s: expected a finite"),
        (lambda rows: [rows[0], {**rows[1], "reference_velocity": [[0.1, None]]
                                 * len(rows[1]["reference_velocity"])}],
         r":2: reference_velocity\[0\]: expected a finite"),
        (lambda rows: [rows[0], rows[2], rows[1]], r":3: time_s: .* times must increase"),
        (lambda rows: [rows[0], {**rows[1], "robot": "robot one"}], r":2: robot: expected"),
        (lambda rows: [rows[0], {**rows[1], "handback_s": 99.0}], r":2: handback_s"),
    ],
)
def test_bad_recordings_name_line_and_field(tmp_path, mutate, message):
    rows = mutate(_good_recording(tmp_path))
    path = tmp_path / "bad.jsonl"
    path.write_text("".join(json.dumps(r, allow_nan=True) + "\n" for r in rows))
    with pytest.raises(RecordingError, match=message):  # at load, or at reset (durations)
        RecordedHuman(path).reset(load_scenario("paper_sim"), 1, 3,
                                  [np.random.SeedSequence(0)])


def test_unknown_robot_is_rejected_at_reset(tmp_path):
    rows = _good_recording(tmp_path)
    rows[1]["robot"] = "robot_7"
    path = tmp_path / "bad.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    env = hmrcs_v0.parallel_env(human=f"recorded:{path}")
    with pytest.raises(RecordingError, match=r"bad\.jsonl:2: robot: unknown robot 'robot_7'"):
        env.reset(seed=0)


def test_recording_writes_are_atomic_and_leave_no_temp_files(tmp_path):
    path = tmp_path / "run.jsonl"
    evaluate("paper_sim", "fsa", "scripted", [0], record_humans=path)
    assert [p.name for p in tmp_path.iterdir()] == ["run.jsonl"]
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's 0600


# ------------------------------------------------------------------ pluggability
def test_make_human_names_and_errors(tmp_path):
    assert isinstance(make_human("scripted"), ScriptedHuman)
    assert isinstance(make_human("ddm", noise=0.5), DDMHuman)
    with pytest.raises(ValueError, match="unknown model 'ddn'"):
        make_human("ddn")
    with pytest.raises(ValueError, match="recorded:"):
        make_human("recorded:")
    with pytest.raises(RecordingError, match="cannot read"):
        make_human(f"recorded:{tmp_path / 'none.jsonl'}")
    with pytest.raises(ValueError, match="reaction_delay"):
        ScriptedHuman(reaction_delay=-1.0)


def test_any_trigger_pairs_with_any_control():
    human = ComposedHuman(DDMTrigger(noise=0.5), DetourControl(speed=0.8), name="mine")
    _, env = _trajectory(human, 0, steps=2000)
    assert env.episode_metrics()["robot_1"]["interventions"] == 2


def test_entry_point_registered_model(tmp_path, monkeypatch):
    (tmp_path / "toy_humans.py").write_text(textwrap.dedent("""
        from hmrcs_marl.human_models import ScriptedHuman

        class Impatient(ScriptedHuman):
            name = "impatient"

            def __init__(self, **kw):
                super().__init__(reaction_delay=0.0, **kw)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib.metadata as md

    ep = md.EntryPoint(name="impatient", value="toy_humans:Impatient",
                       group="hmrcs_marl.human_models")
    real = md.entry_points
    monkeypatch.setattr(md, "entry_points",
                        lambda **kw: [ep] if kw.get("group") == ep.group else real(**kw))
    human = make_human("impatient")
    assert human.name == "impatient"
    res = evaluate("paper_sim", "fsa", "impatient", [0])
    assert res["human"] == "impatient"
    slow = evaluate("paper_sim", "fsa", "scripted", [0])
    assert res["summary"]["waiting_s"] < slow["summary"]["waiting_s"]


# ------------------------------------------------------------------ operators
class _HelpBoth:
    """Robots 0 and 1 request help (WT) from the first step until they have been helped once;
    robot 2 drives on."""

    def reset(self):
        pass

    def act(self, obs, infos):
        return {a: (2 if a in ("robot_0", "robot_1") and infos[a]["interventions"] == 0 else 0)
                for a in obs}


def _waits(human):
    env = hmrcs_v0.parallel_env(human=human, max_cycles=200)
    sup = _HelpBoth()
    obs, infos = env.reset(seed=0)
    while env.agents:
        obs, _, _, _, infos = env.step(sup.act(obs, infos))
    c = env.engine.counters
    return c.waits[0][0], c.waits[0][1]


def test_shared_operator_queues_the_second_robot():
    # threshold 0: the human reacts to any request after its 1 s reaction delay
    per_robot = _waits(PerRobotOperators([ScriptedHuman(threshold=0.0) for _ in range(3)]))
    shared = _waits(SharedOperator(ScriptedHuman(threshold=0.0)))
    assert per_robot[0][0] == pytest.approx(1.0) and per_robot[1][0] == pytest.approx(1.0)
    assert shared[0][0] == pytest.approx(1.0)  # first in the queue: served at once
    # the second waits for the first intervention to end, then for the reaction delay
    assert shared[1][0] > shared[0][0] + 1.0 - 1e-9


def test_per_robot_operators_need_one_model_per_robot():
    env = hmrcs_v0.parallel_env(human=PerRobotOperators(["scripted", "ddm"]))
    with pytest.raises(ValueError, match="2 models for 3 robots"):
        env.reset(seed=0)


# ------------------------------------------------------------------ reproduction
@pytest.mark.slow
def test_fsa_with_ddm_human_takes_robot_1_over_at_both_traps():
    res = evaluate("paper_sim", "fsa", "ddm", range(10))
    for ep in res["episodes"]:
        assert ep["robots"]["robot_1"]["interventions"] == 2, ep["seed"]
        assert ep["total"]["interventions"] == 2, ep["seed"]
        assert ep["total"]["collisions"] == 0
        assert all(w > 0 for w in ep["waits"]["robot_1"])


# ------------------------------------------------------------------ the compiled steps
def _situation_arrays(rng, shape):
    """Random [W, R] inputs of a trigger step, with every combination of flags present."""
    flags = {k: rng.random(shape) < 0.6 for k in ("in_distress", "alive", "driving")}
    return flags, rng.uniform(0.0, 6.0, shape)


@pytest.mark.parametrize("seed", range(3))
def test_the_ddm_kernels_are_ddm_step_and_the_trigger_rule_bit_for_bit(seed):
    from hmrcs_marl.human_models.ddm import ddm_advance, ddm_decide, ddm_step

    rng = np.random.default_rng(seed)
    shape, bound, noise, dt, gain, baseline = (4, 50), 1.5, 0.7, 0.05, 1.5, 2.5
    flags, info = _situation_arrays(rng, shape)
    x = rng.uniform(-2 * bound, 2 * bound, shape)  # some already beyond a bound
    normal, uniform = rng.standard_normal((*shape, 1)), rng.random((*shape, 2))
    # the reference: ddm_step, then DDMTrigger's rule in numpy
    drift = gain * (info - baseline)
    want_x, up, down = ddm_step(x, drift, noise, bound, dt, normal[..., 0], uniform[..., 0],
                                uniform[..., 1])
    watching = flags["in_distress"] & flags["alive"] & ~flags["driving"]
    want_up = up & watching
    want_evidence = np.where(watching & ~want_up & ~down, want_x, 0.0)
    x_next, exponent = np.empty(shape), np.empty((2, *shape))
    ddm_advance(x, gain, info, baseline, noise, np.sqrt(dt), bound, dt, normal, x_next, exponent)
    got_up, got_evidence = np.empty(shape, dtype=bool), np.empty(shape)
    ddm_decide(x, x_next, np.exp(exponent), bound, uniform, flags["in_distress"],
               flags["alive"], flags["driving"], got_up, got_evidence)
    assert x_next.tobytes() == want_x.tobytes()
    assert np.array_equal(got_up, want_up) and want_up.any() and (up & ~watching).any()
    assert got_evidence.tobytes() == want_evidence.tobytes()


def test_the_reaction_delay_kernel_is_the_numpy_rule():
    from hmrcs_marl.human_models.scripted import reaction_delay_step

    rng = np.random.default_rng(0)
    shape, threshold, dt, delay = (5, 40), 4.0, 0.05, 1.0
    steps = np.zeros(shape, dtype=np.int64)
    fired = 0
    for _ in range(40):  # flags that mostly persist, so robots stay above ξ for a while
        flags = {k: rng.random(shape) < p for k, p in (
            ("in_distress", 0.97), ("alive", 0.99), ("driving", 0.02))}
        info = rng.uniform(3.5, 6.0, shape)
        above = flags["in_distress"] & flags["alive"] & (info >= threshold)
        want_steps = np.where(above & ~flags["driving"], steps + 1, 0)
        want = ~flags["driving"] & above & ((want_steps - 1) * dt >= delay - 1e-9)
        got = np.empty(shape, dtype=bool)
        reaction_delay_step(flags["in_distress"], flags["alive"], info, threshold,
                            flags["driving"], dt, delay - 1e-9, steps, got)
        assert np.array_equal(steps, want_steps) and np.array_equal(got, want)
        fired += int(want.sum())
    assert fired > 0  # (take-overs after the delay happened)


def test_the_hand_over_kernel_is_the_numpy_rule():
    from hmrcs_marl.human_models.base import DECIDING, HUMAN, IDLE
    from hmrcs_marl.human_models.composed import hand_over_status

    rng = np.random.default_rng(1)
    shape = (6, 30)
    driving, handed, started, distress = (rng.random((4, *shape)) < 0.5)
    want_driving = driving & ~(handed & ~started)
    want = np.where(want_driving, HUMAN, np.where(distress, DECIDING, IDLE)).astype(np.int8)
    status = np.empty(shape, dtype=np.int8)
    assert hand_over_status(driving, handed, started, distress, HUMAN, DECIDING, IDLE, status)
    assert np.array_equal(driving, want_driving) and np.array_equal(status, want)
    none = np.zeros(shape, dtype=bool)
    assert not hand_over_status(none, handed, started, distress, HUMAN, DECIDING, IDLE, status)
