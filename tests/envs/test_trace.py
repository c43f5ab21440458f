"""Episode traces: the file format (round trip, version, validation), recording (same
trajectory with and without, the events), the vector env's traced worlds, the CLI."""

import hashlib
import io
import json

import numpy as np
import pytest
from helpers import ROOT
from helpers.scenes import short_scenario

from hmrcs_marl import load_scenario
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.envs.trace import (
    ARRAYS,
    TRACE_VERSION,
    Trace,
    TraceError,
    TraceVersionError,
    load_trace,
    save_trace,
    trace_events,
    trace_header,
)
from hmrcs_marl.envs.vector import HMRCSVectorEnv
from hmrcs_marl.fileio import OutputError


def _synthetic_trace(steps=5, seed=0) -> Trace:
    """A trace of paper_sim's shape with random values (the format tests need no episode)."""
    sc = load_scenario("paper_sim")
    T, R, O = steps + 1, len(sc.robots), len(sc.obstacles)
    sizes = {"T": T, "R": R, "O": O}
    rng = np.random.default_rng(seed)
    arrays = {}
    for name, spec in ARRAYS.items():
        shape = tuple(sizes[a] if isinstance(a, str) else a for a in spec.axes)
        arrays[name] = {"f": lambda s: rng.normal(size=s), "i": lambda s: rng.integers(0, 3, s),
                        "b": lambda s: rng.random(s) < 0.5}[spec.kind](shape)
        if spec.minimum is not None and spec.kind == "f":  # (distances, the potential)
            arrays[name] = np.abs(arrays[name])
    arrays["t"] = np.arange(T) * sc.dt
    events = [{"step": 2, "t": 2 * sc.dt, "robot": "robot_1", "kind": "take_over"}]
    return Trace(trace_header(sc, human="ddm", seed=3, steps=steps), arrays, events)


def test_round_trip_keeps_every_array_bit_for_bit_and_the_header_and_events(tmp_path):
    trace = _synthetic_trace()
    path = save_trace(tmp_path / "a.npz", trace)
    back = load_trace(path)
    assert set(back.arrays) == set(ARRAYS)
    for name in ARRAYS:
        np.testing.assert_array_equal(back[name], trace[name])
        assert back[name].dtype == trace[name].dtype
    assert back.header == json.loads(json.dumps(trace.header))
    assert back.events == trace.events
    assert back.num_steps == 5 and back.robots == ["robot_0", "robot_1", "robot_2"]
    assert back.obstacles.shape == (8, 2)


def test_save_refuses_an_existing_file_without_force(tmp_path):
    path = save_trace(tmp_path / "a.npz", _synthetic_trace(seed=0))
    with pytest.raises(OutputError, match="exists; pass --force"):
        save_trace(path, _synthetic_trace(seed=1))
    save_trace(path, _synthetic_trace(seed=1), force=True)
    np.testing.assert_array_equal(load_trace(path)["reward"], _synthetic_trace(seed=1)["reward"])


def _rewrite(path, out, *, header=None, drop=None, replace=None):
    """Copy a trace file with a changed header, an array left out or replaced."""
    with np.load(path) as npz:
        members = {k: npz[k] for k in npz.files}
    if header is not None:
        members["header.json"] = np.array(json.dumps(header))
    if drop:
        del members[drop]
    if replace:
        members.update(replace)
    buf = io.BytesIO()
    np.savez(buf, **members)
    out.write_bytes(buf.getvalue())
    return out


def test_a_trace_of_another_version_is_refused_naming_file_and_versions(tmp_path):
    trace = _synthetic_trace()
    path = save_trace(tmp_path / "a.npz", trace)
    old = _rewrite(path, tmp_path / "old.npz", header={**trace.header, "version": 99})
    with pytest.raises(TraceVersionError) as err:
        load_trace(old)
    assert str(old) in str(err.value) and "99" in str(err.value)
    assert f"reads version {TRACE_VERSION}" in str(err.value)


def test_load_names_the_file_and_the_array_or_field_that_is_wrong(tmp_path):
    trace = _synthetic_trace()
    path = save_trace(tmp_path / "a.npz", trace)
    with pytest.raises(TraceError, match=r"b\.npz: missing array\(s\) potential"):
        load_trace(_rewrite(path, tmp_path / "b.npz", drop="potential"))
    with pytest.raises(TraceError, match=r"unknown array\(s\) bogus"):
        load_trace(_rewrite(path, tmp_path / "c.npz", replace={"bogus": np.zeros(3)}))
    with pytest.raises(TraceError, match=r"array 'position' is float64 \(6, 3\), expected"):
        load_trace(_rewrite(path, tmp_path / "d.npz", replace={"position": np.zeros((6, 3))}))
    header = {k: v for k, v in trace.header.items() if k != "d_safe"}
    with pytest.raises(TraceError, match=r"header field\(s\) missing: d_safe"):
        load_trace(_rewrite(path, tmp_path / "e.npz", header=header))
    (tmp_path / "f.npz").write_text("not a zip")
    with pytest.raises(TraceError, match=r"f\.npz: not a trace file"):
        load_trace(tmp_path / "f.npz")
    bad = Trace(trace.header, trace.arrays, [{"step": 1, "t": 0.05, "robot": "robot_0",
                                              "kind": "explosion"}])
    with pytest.raises(TraceError, match="kind 'explosion'"):
        save_trace(tmp_path / "g.npz", bad)
    assert not (tmp_path / "g.npz").exists()


# --------------------------------------------------------------------------- recording
def _digest(h, value):
    """Feed obs / rewards / infos into a hash, in a fixed order."""
    if isinstance(value, dict):
        for k in sorted(value):
            h.update(str(k).encode())
            _digest(h, value[k])
    elif isinstance(value, np.ndarray):
        h.update(value.dtype.str.encode() + str(value.shape).encode() + value.tobytes())
    else:
        h.update(repr(value).encode())


def _episode(scenario, human, traced, steps, seed=3):
    """Step hmrcs_v0 with a fixed stream of orders; the hash of every obs/reward/info and,
    when traced, the trace and the infos seen at each step."""
    env = hmrcs_v0.parallel_env(scenario=scenario, human=human, max_cycles=steps,
                                record_trace=traced)
    rng = np.random.default_rng(11)
    h = hashlib.sha256()
    obs, infos = env.reset(seed=seed)
    _digest(h, (obs, infos))
    seen = [infos]
    while env.agents:
        step = env.step({a: int(rng.integers(3)) for a in env.agents})
        for part in step:
            _digest(h, part)
        seen.append(step[4])
    return h.hexdigest(), (env.trace("random") if traced else None), seen


@pytest.mark.parametrize("scenario, human", [("paper_sim", "ddm"),
                                             ("paper_experiment", "ddm")])
def test_recording_a_trace_does_not_change_the_trajectory(scenario, human):
    """paper_sim with a DDM human; paper_experiment adds UWB noise and the Kalman filter."""
    plain, _, _ = _episode(scenario, human, False, 150)
    traced, trace, _ = _episode(scenario, human, True, 150)
    assert traced == plain
    assert trace.num_steps == 150


def test_the_trace_holds_what_the_infos_reported_at_every_step():
    _, trace, seen = _episode("paper_experiment", "ddm", True, 120)
    R = trace.num_robots
    for k, infos in enumerate(seen):
        for r in range(R):
            i = infos[f"robot_{r}"]
            np.testing.assert_array_equal(trace["position"][k, r], i["position"])
            np.testing.assert_array_equal(trace["estimated_position"][k, r],
                                          i["estimated_position"])
            np.testing.assert_array_equal(trace["desired_position"][k, r],
                                          i["desired_position"])
            assert trace["decision_information"][k, r] == i["decision_information"]
            assert trace["in_distress"][k, r] == i["in_distress"]
            assert trace["mode"][k, r] == i["mode"]  # the same codes (-1 before a step)
            assert trace["operator_state"][k, r] == i["intervention"]
            if k > 0:
                assert trace["ddm_evidence"][k, r] == i["ddm_evidence"]
    assert trace.header["ddm_threshold"] == 1.48 and trace.header["human"] == "ddm"
    assert np.isnan(trace["reward"][0]).all() and (trace["mode"][0] == -1).all()
    np.testing.assert_array_equal(trace.t, np.arange(121) * 0.05)
    # UWB: the estimate is not the truth
    assert not np.array_equal(trace["position"][1:], trace["estimated_position"][1:])


def test_take_over_hand_back_and_distress_events_match_the_counters():
    """paper_sim, FSA, DDM: robot_1 stalls in the o3-o7 gap, the human takes over and hands
    back; every take-over in the infos' counters is one take_over event."""
    from hmrcs_marl.agents.fsa import FSASupervisor

    env = hmrcs_v0.parallel_env(scenario="paper_sim", human="ddm", max_cycles=700,
                                record_trace=True)
    sup = FSASupervisor(env.scenario)
    sup.reset()
    obs, infos = env.reset(seed=0)
    while env.agents:
        obs, _, _, _, infos = env.step(sup.act(obs, infos))
    trace = env.trace("fsa")
    for a in env.possible_agents:
        assert len(trace.events_of("take_over", a)) == infos[a]["interventions"]
    (take,) = trace.events_of("take_over", "robot_1")
    (back,) = trace.events_of("hand_back", "robot_1")
    onsets = [e["step"] for e in trace.events_of("distress_onset", "robot_1")]
    assert onsets and min(onsets) < take["step"] < back["step"]
    k = take["step"]
    ht = trace.mode_names.index("HT")
    assert trace["mode"][k, 1] == ht and trace["mode"][k - 1, 1] != ht
    assert trace["mode"][back["step"], 1] != ht and back["from"] == "HT"
    assert trace["ddm_evidence"][k - 1, 1] > 0  # the evidence rose to the take-over


def test_a_collision_is_an_event_at_the_step_it_happens():
    def mt_run(**overrides):  # plain MT: motion alone (J = I leaves avoidance no room)
        env = hmrcs_v0.parallel_env(scenario="paper_sim", human="scripted", max_cycles=150,
                                    record_trace=True, human__reaction_delay=1000.0,
                                    **overrides)
        env.reset(seed=0)
        while env.agents:
            env.step({a: 0 for a in env.agents})
        return env.trace()

    free = mt_run()
    assert not free.events_of("collision")
    # an obstacle where robot_0 passes at step 100
    where = [float(x) for x in free["position"][100, 0]]
    trace = mt_run(obstacles=[{"position": where, "newly_detected": False}])
    hits = trace.events_of("collision")
    assert hits, "MT alone should run some robot into an obstacle"
    for e in hits:
        r = trace.robots.index(e["robot"])
        assert trace["collided"][e["step"], r] and not trace["collided"][e["step"] - 1, r]
        assert not trace["alive"][e["step"], r]  # terminate_on_collision
        # a stopped robot has no order and no reward after its collision
        assert (trace["action"][e["step"] + 1:, r] == -1).all()
        assert np.isnan(trace["reward"][e["step"] + 1:, r]).all()


def test_failed_reloads_take_their_reasons_and_memories_from_the_knowledge_base():
    """The knowledge base's own events, dated at the situation it saw (one step before the
    row the step wrote), give a failed reload its reasons and a memorized event."""
    trace = _synthetic_trace(steps=8)
    arrays = dict(trace.arrays)
    arrays["in_distress"] = np.zeros((9, 3), bool)
    arrays["collided"] = np.zeros((9, 3), bool)
    arrays["mode"] = np.zeros((9, 3), np.int64)
    arrays["mode"][0] = -1
    kt = trace.mode_names.index("KT")
    arrays["mode"][3:5, 2] = kt  # a reload at row 3, failed at row 5 (back to MT)
    arrays["failed_reload"] = np.zeros((9, 3), bool)
    arrays["failed_reload"][5, 2] = True
    kb = [{"event": "failed_reload", "robot": "robot_2", "time_s": 4 * 0.05,
           "reasons": ["off_path", "too_long"], "memory": 7},
          {"event": "memorized", "robot": "robot_0", "time_s": 6 * 0.05, "memory": 8,
           "steps": 40}]
    events = trace_events(arrays, trace.header, kb)
    kinds = [(e["step"], e["robot"], e["kind"]) for e in events]
    assert kinds == [(3, "robot_2", "reload"), (5, "robot_2", "hand_back"),
                     (5, "robot_2", "failed_reload"), (7, "robot_0", "memorized")]
    failed = events[2]
    assert failed["reasons"] == ["off_path", "too_long"] and failed["memory"] == 7
    assert events[1]["from"] == "KT" and events[3]["memory"] == 8


def test_vector_env_traces_only_the_chosen_worlds_and_each_equals_hmrcs_v0():
    steps = 60
    rng = np.random.default_rng(2)
    actions = rng.integers(0, 3, size=(2 * steps + 5, 4, 3))
    env = HMRCSVectorEnv(4, scenario="paper_experiment", human="ddm", max_cycles=steps,
                         trace_worlds=[2])
    env.reset(seed=[9, 7, 5, 3])
    assert env._tracer._buf["position"].shape == (steps + 1, 1, 3, 2)  # preallocated, 1 world
    for a in actions:
        env.step(a)
    traces = env.pop_traces()
    assert [(t.header["world"], t.header["episode"], t.header["seed"]) for t in traces] == [
        (2, 0, 5), (2, 1, 5)]
    assert env.pop_traces() == [] and env.trace(2).num_steps == 5  # the third, so far
    with pytest.raises(ValueError, match="world 0 is not traced"):
        env.trace(0)
    # world 2's first episode is hmrcs_v0's with world 2's seed and orders
    single = hmrcs_v0.parallel_env(scenario="paper_experiment", human="ddm", max_cycles=steps,
                                   record_trace=True)
    single.reset(seed=5)
    for a in actions[:steps]:
        single.step({n: int(a[2, i]) for i, n in enumerate(single.possible_agents)
                     if n in single.agents})
    one = single.trace()
    for name in ARRAYS:
        np.testing.assert_array_equal(traces[0][name], one[name], err_msg=name)
    assert traces[0].events == one.events


def test_trace_worlds_are_checked():
    for bad in ([], [4], [0, 0], [True]):
        with pytest.raises(ValueError, match=r"trace_worlds: expected distinct world indices"):
            HMRCSVectorEnv(4, trace_worlds=bad)


# --------------------------------------------------------------------------- runner, CLI
def test_run_episode_writes_its_trace_and_refuses_to_replace_it(tmp_path):
    from hmrcs_marl.eval.runner import run_episode

    path = tmp_path / "t.npz"
    run_episode("paper_sim", "fsa", "scripted", 4, record_trace=path, max_cycles=30)
    trace = load_trace(path)
    h = trace.header
    assert (h["supervisor"], h["human"], h["seed"], h["scenario"]) == ("fsa", "scripted", 4,
                                                                       "paper_sim")
    assert trace.num_steps == 30 and h["ddm_threshold"] is None
    assert h["scenario_config"] == load_scenario("paper_sim").to_dict()
    before = path.read_bytes()
    with pytest.raises(OutputError, match="exists"):
        run_episode("paper_sim", "fsa", "scripted", 5, record_trace=path, max_cycles=30)
    assert path.read_bytes() == before
    run_episode("paper_sim", "fsa", "scripted", 5, record_trace=path, max_cycles=30,
                force=True)
    assert load_trace(path).header["seed"] == 5
    # deterministic: the same episode gives the same file, byte for byte
    run_episode("paper_sim", "fsa", "scripted", 4, record_trace=tmp_path / "again.npz",
                max_cycles=30)
    assert (tmp_path / "again.npz").read_bytes() == before


def test_eval_trace_writes_one_trace_per_seed(tmp_path, capsys):
    from hmrcs_marl.cli.main import main

    scenario = short_scenario(tmp_path)
    out = tmp_path / "traces"
    assert main(["eval", "--scenario", str(scenario), "--seeds", "0,2", "--human", "ddm",
                 "--trace", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["trace_seed0.npz", "trace_seed2.npz"]
    t2 = load_trace(out / "trace_seed2.npz")
    assert (t2.header["seed"], t2.header["scenario"], t2.num_steps) == (2, "short_sim", 20)
    assert t2.header["supervisor"] == "fsa" and t2.header["ddm_threshold"] == 4.0
    capsys.readouterr()
    # again: refused before any episode, in one line, the traces untouched
    stamp = (out / "trace_seed0.npz").stat().st_mtime_ns
    assert main(["eval", "--scenario", str(scenario), "--seeds", "0,2", "--trace",
                 str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hmrcs eval: error: ") and "trace_seed0.npz" in err and "--force" in err
    assert "\n" not in err and (out / "trace_seed0.npz").stat().st_mtime_ns == stamp
    (tmp_path / "file").write_text("x")
    assert main(["eval", "--scenario", str(scenario), "--seeds", "0", "--trace",
                 str(tmp_path / "file")]) == 2
    assert "expected a folder for the traces" in capsys.readouterr().err


def test_bench_trace_quick_prints_the_overhead(capsys):
    from hmrcs_marl.cli.main import main

    assert main(["bench", "trace", "--quick"]) == 0
    out = capsys.readouterr().out
    assert "hmrcs_v0, 1 world" in out and "overhead" in out and "trace_worlds=[0]" in out


def test_docs_traces_md_lists_every_array_header_field_and_event_as_the_code_does():
    import re

    from hmrcs_marl.envs.trace import EVENT_KINDS, HEADER_FIELDS

    doc = (ROOT / "docs" / "traces.md").read_text("utf-8")
    rows = {m[0]: m[1:] for m in re.findall(
        r"^\| `(\w+)` \| \[([^\]]*)\] \| (\w+) \| ([^|]+?) \|", doc, flags=re.M)}
    dtypes = {"f": "float64", "i": "int64", "b": "bool"}
    assert set(rows) == set(ARRAYS)
    for name, spec in ARRAYS.items():
        assert rows[name] == (", ".join(str(a) for a in spec.axes), dtypes[spec.kind],
                              spec.unit or "–"), name
    header = doc[doc.index("## Header"):doc.index("## Events")]
    fields = set(re.findall(r"^\| `(\w+)` \| ", header, flags=re.M))
    assert fields == set(HEADER_FIELDS)
    kinds = set(re.findall(r"^\| `(\w+)` \| (?:`|[a-z])", doc, flags=re.M)) & set(EVENT_KINDS)
    assert kinds == set(EVENT_KINDS)


def test_hmrcs_v0_trace_arguments_are_checked():
    with pytest.raises(TypeError, match="record_trace: expected True or False"):
        hmrcs_v0.parallel_env(record_trace="t.npz")
    env = hmrcs_v0.parallel_env(record_trace=True)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before trace\(\)"):
        env.trace()
    with pytest.raises(RuntimeError, match=r"record_trace=True"):
        hmrcs_v0.parallel_env().trace()
