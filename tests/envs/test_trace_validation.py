"""Trace files that load as archives but hold impossible values (issue 23, section 3): each is
refused by ``load_trace`` in one line naming the file and the field, before anything large is
allocated, and ``hmrcs plot`` / ``hmrcs render`` print that line instead of a traceback."""

import io
import json
import pickle
import zipfile

import numpy as np
import pytest
from helpers.cli import run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hmrcs_marl import load_scenario
from hmrcs_marl.envs.trace import ARRAYS, Trace, TraceError, load_trace, save_trace, trace_header

SC = load_scenario("paper_sim")
STEPS = 5  # T = 6 rows, R = 3 robots, O = 8 obstacles


def _trace() -> Trace:
    """A valid paper_sim-shaped trace of STEPS steps (values in their ranges)."""
    T, R, O = STEPS + 1, len(SC.robots), len(SC.obstacles)
    sizes = {"T": T, "R": R, "O": O}
    rng = np.random.default_rng(0)
    arrays = {}
    for name, spec in ARRAYS.items():
        shape = tuple(sizes[a] if isinstance(a, str) else a for a in spec.axes)
        arrays[name] = {"f": lambda s: np.abs(rng.normal(size=s)),
                        "i": lambda s: rng.integers(0, 3, s),
                        "b": lambda s: rng.random(s) < 0.5}[spec.kind](shape)
    arrays["t"] = np.arange(T) * SC.dt
    arrays["mode"][0] = -1
    events = [{"step": 2, "t": 2 * SC.dt, "robot": "robot_1", "kind": "take_over"}]
    return Trace(trace_header(SC, human="ddm", seed=3, steps=STEPS), arrays, events)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A valid trace file, written by save_trace."""
    return save_trace(tmp_path_factory.mktemp("traces") / "good.npz", _trace())


def _members(path) -> dict[str, np.ndarray]:
    with np.load(path) as npz:
        return {k: npz[k] for k in npz.files}


def _write(out, members: dict[str, np.ndarray]):
    """An ``.npz`` of ``members`` (np.savez: object arrays pickled, as a careless writer
    would)."""
    buf = io.BytesIO()
    np.savez(buf, **members)
    out.write_bytes(buf.getvalue())
    return out


def _changed(good, out, *, header=None, events=None, **arrays):
    """A copy of ``good`` with header fields, the events or arrays changed."""
    members = _members(good)
    if header is not None:
        h = json.loads(str(members["header.json"]))
        members["header.json"] = np.array(json.dumps({**h, **header}))
    if events is not None:
        members["events.json"] = np.array(json.dumps(events))
    for name, change in arrays.items():
        members[name] = change(members[name].copy())
    return _write(out, members)


def _set(index, value):
    def change(a):
        a[index] = value
        return a
    return change


def _refused(path, *fragments):
    """load_trace refuses ``path`` in one line naming it and every fragment."""
    with pytest.raises(TraceError) as err:
        load_trace(path)
    message = str(err.value)
    assert "\n" not in message and message.startswith(str(path)), message
    for fragment in fragments:
        assert fragment in message, message
    assert "allow_pickle" not in message and "weights_only" not in message
    return message


# ------------------------------------------------------------------------- sizes first
def _npy_claiming(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    """A ``.npy`` header claiming ``shape`` followed by 16 bytes of data."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue() + bytes(16)


def _with_raw_members(good, out, raw: dict[str, bytes], header=None):
    """A copy of ``good`` with members' bytes replaced (``raw``: name → ``.npy`` bytes) and
    header fields changed (deflated)."""
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            name = info.filename[:-4]
            if name in raw:
                data = raw[name]
            elif header is not None and name == "header.json":
                buf = io.BytesIO()
                h = json.loads(str(np.lib.format.read_array(io.BytesIO(data))))
                np.lib.format.write_array(buf, np.array(json.dumps({**h, **header})))
                data = buf.getvalue()
            dst.writestr(info.filename, data)
    return out


def test_a_member_claiming_a_trillion_elements_is_refused_before_it_is_allocated(good, tmp_path):
    bad = _with_raw_members(good, tmp_path / "huge.npz", {"t": _npy_claiming((10**12,))})
    assert bad.stat().st_size < 20_000  # (the claim, not the data: old code asked for 7 TiB)
    _refused(bad, "array 't' is float64 (1000000000000,), expected [T] = (6,)")
    # the header agreeing with the claims: the members' bytes cannot hold them
    T, sizes = 10**12, {"R": 3, "O": 8}
    claims = {name: _npy_claiming(tuple(T if a == "T" else sizes.get(a, a) for a in spec.axes),
                                  {"f": "<f8", "i": "<i8", "b": "|b1"}[spec.kind])
              for name, spec in ARRAYS.items()}
    bad = _with_raw_members(good, tmp_path / "huge2.npz", claims, header={"steps": T - 1})
    _refused(bad, "t: its .npy header claims float64 (1000000000000,) (8000000000000 bytes), "
                  "more than the member's")


def test_a_huge_header_text_claim_is_refused(good, tmp_path):
    bad = _with_raw_members(good, tmp_path / "text.npz",
                            {"header.json": _npy_claiming((), "<U100000000")})
    _refused(bad, "header.json: its .npy header claims <U100000000 () (400000000 bytes)")


def test_a_member_with_a_huge_npy_header_is_refused_without_numpys_unsafe_advice(good,
                                                                                 tmp_path):
    text = "{'descr': '<f8', 'fortran_order': False, 'shape': (6,), }" + " " * 20_000 + "\n"
    raw = b"\x93NUMPY\x02\x00" + len(text).to_bytes(4, "little") + text.encode() + bytes(48)
    bad = _with_raw_members(good, tmp_path / "long.npz", {"t": raw})
    _refused(bad, "t: its .npy header is 20058 bytes, more than the 10000")  # (not numpy's)


# ------------------------------------------------------------------------- the header
@pytest.mark.parametrize("header, fragments", [
    ({"version": True}, ["trace format version True; this package reads version 1"]),
    ({"dt": 0}, ["header field 'dt': expected a positive number of seconds, got 0"]),
    ({"dt": -0.05}, ["header field 'dt'", "got -0.05"]),
    ({"dt": float("nan")}, ["header field 'dt'", "got nan"]),
    ({"dt": "0.05"}, ["header field 'dt'"]),
    ({"dt": 1e6}, ["header field 'dt': 1000000.0 is not its scenario_config's 0.05"]),
    ({"d_safe": 1e300}, ["header field 'd_safe': 1e+300 is not its scenario_config's 1.8"]),
    ({"obstacles": [[1e300, 0.0]] * 8}, ["header field 'obstacles[0]': [1e+300, 0.0] is not "
                                         "its scenario_config's [10.2, 12.3]"]),
    ({"obstacles": [[1.0, 2.0]] * 9}, ["header field 'obstacles': 9 entries, its "
                                       "scenario_config has 8"]),
    ({"robots": ["robot_0", "b", "c"]}, ["header field 'robots[1]': 'b' is not its "
                                         "scenario_config's 'robot_1'"]),
    ({"ddm_threshold": 7.0}, ["header field 'ddm_threshold': 7.0 is not its scenario_config's "
                              "decision.threshold"]),
    ({"mode_names": []}, ["header field 'mode_names': expected a non-empty list of distinct "
                          "names, got []"]),
    ({"operator_states": ["idle", "idle"]}, ["header field 'operator_states'"]),
    ({"robots": []}, ["header field 'robots'"]),
    ({"steps": -1}, ["header field 'steps': expected an integer >= 0"]),
    ({"steps": 2.5}, ["header field 'steps'"]),
    ({"obstacles": [[1.0, 2.0, 3.0]] * 8}, ["header field 'obstacles': obstacle 0 is "
                                            "[1.0, 2.0, 3.0], expected [x, y]"]),
    ({"obstacles": [[1.0, float("inf")]] * 8}, ["header field 'obstacles': obstacle 0"]),
    ({"starts": [[1.0, 2.0]]}, ["header field 'starts': expected 3 points"]),
    ({"d_safe": -1.8}, ["header field 'd_safe': expected a finite distance >= 0 (m)"]),
    ({"alert_level": None}, ["header field 'alert_level'"]),
    ({"ddm_threshold": 0}, ["header field 'ddm_threshold'"]),
    ({"seed": "three"}, ["header field 'seed'"]),
    ({"scenario_config": {"scenario": {"name": "x"}, "robots": []}},
     ["header field 'scenario_config'"]),
])
def test_a_bad_header_field_is_named(good, tmp_path, header, fragments):
    _refused(_changed(good, tmp_path / "h.npz", header=header), *fragments)


# ------------------------------------------------------------------------- array values
R1 = 1  # robot_1


@pytest.mark.parametrize("name, index, value, fragments", [
    ("mode", (3, R1), 99, ["mode: value 99 at step 3, robot_1 is not an index into "
                           "mode_names (-1..4)"]),
    ("mode", (3, R1), -5, ["mode: value -5 at step 3, robot_1"]),
    ("operator_state", (2, 0), 77, ["operator_state: value 77 at step 2, robot_0 is not an "
                                    "index into operator_states (0..3)"]),
    ("operator_state", (2, 0), -1, ["operator_state: value -1"]),
    ("action", (4, 2), 3, ["action: value 3 at step 4, robot_2 is not an index into "
                           "order_names (-1..2)"]),
    ("position", (3, R1, 1), np.nan, ["position: value nan at step 3, robot_1, y is not a "
                                      "number in [-1e+12, 1e+12] m"]),
    ("position", (3, R1, 0), 1e300, ["position: value 1e+300 at step 3, robot_1, x"]),
    ("position", (0, 0, 0), np.inf, ["position: value inf at step 0, robot_0, x"]),
    ("velocity", (1, 2, 0), -np.inf, ["velocity: value -inf"]),
    ("desired_position", (5, 0, 0), np.nan, ["desired_position: value nan"]),
    ("tracking_error", (2, 0), -1.0, ["tracking_error: value -1 at step 2, robot_0 is not "
                                      "a number in [0, 1e+12] m"]),
    ("obstacle_distance", (2, 0, 4), np.inf, ["obstacle_distance: value inf at step 2, "
                                              "robot_0, obstacle 4 is not a number in [0, "
                                              "1e+12] m (or NaN)"]),
    ("ddm_evidence", (2, 0), -1e13, ["ddm_evidence: value -1e+13"]),
    ("reward", (2, 0), np.inf, ["reward: value inf"]),
    ("t", (3,), np.nan, ["t: value nan at step 3"]),
])
def test_an_impossible_array_value_is_named_with_its_step_and_robot(good, tmp_path, name, index,
                                                                     value, fragments):
    _refused(_changed(good, tmp_path / "a.npz", **{name: _set(index, value)}), *fragments)


def test_nan_is_kept_where_the_format_allows_it(good, tmp_path):
    nan = {n: _set((1, 0), np.nan) for n in ("ddm_evidence", "reward", "min_obstacle_distance",
                                             "obstacle_distance")}
    back = load_trace(_changed(good, tmp_path / "nan.npz", **nan))
    assert np.isnan(back["reward"][1, 0]) and np.isnan(back["obstacle_distance"][1, 0]).all()


def test_time_that_does_not_increase_is_refused(good, tmp_path):
    bad = _changed(good, tmp_path / "rev.npz", t=lambda t: t[::-1].copy())
    _refused(bad, "t: not increasing at step 1 (0.2 s after 0.25 s)")
    _refused(_changed(good, tmp_path / "flat.npz", t=_set(3, 0.1)), "t: not increasing at step 3")


# ------------------------------------------------------------------------- events
@pytest.mark.parametrize("event, fragment", [
    ({"robot": "robot_99"}, "event 0: robot 'robot_99' is not one of the trace's robots "
                            "(robot_0, robot_1, robot_2)"),
    ({"step": 10**9}, "event 0: step 1000000000 is not a step of the trace (0..5)"),
    ({"step": -1}, "event 0: step -1"),
    ({"step": 2.0}, "event 0: step 2.0"),
    ({"t": None}, "event 0: t None is not a finite time (s)"),
])
def test_an_event_outside_the_trace_is_refused(good, tmp_path, event, fragment):
    e = {"step": 2, "t": 0.1, "robot": "robot_1", "kind": "take_over", **event}
    _refused(_changed(good, tmp_path / "e.npz", events=[e]), fragment)


# ------------------------------------------------------------------------- not traces at all
def test_a_text_file_or_pickled_array_is_refused_without_numpys_unsafe_advice(good, tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("step,x\n0,1.0\n")
    _refused(text, "not a trace file (.npz archive)")
    pickled = tmp_path / "pickled.npz"
    pickled.write_bytes(pickle.dumps({"position": [1, 2]}))
    _refused(pickled, "not a trace file")
    npy = tmp_path / "array.npz"  # a bare .npy, not an archive
    np.save(npy.with_suffix(".npy"), np.zeros(3))
    npy.write_bytes(npy.with_suffix(".npy").read_bytes())
    _refused(npy, "not a trace file")
    objects = _changed(good, tmp_path / "objects.npz",
                       position=lambda a: np.array([{"x": 1.0}] * 2, dtype=object))
    _refused(objects, "position: holds Python objects (a pickled array)")
    events = _members(good)
    events["events.json"] = np.array([{"kind": "take_over"}], dtype=object)
    _refused(_write(tmp_path / "obj_events.npz", events), "events.json: holds Python objects")


def test_a_valid_trace_still_loads_and_save_refuses_what_load_would(good, tmp_path):
    back = load_trace(good)
    assert back.num_steps == STEPS and back.obstacles.shape == (8, 2)
    trace = _trace()
    trace.arrays["mode"][2, 0] = 99
    with pytest.raises(TraceError, match=r"bad\.npz: mode: value 99 at step 2, robot_0"):
        save_trace(tmp_path / "bad.npz", trace)
    assert not (tmp_path / "bad.npz").exists()


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from([n for n, s in ARRAYS.items() if s.kind == "i"]),
       step=st.integers(0, STEPS), robot=st.integers(0, 2), value=st.integers(-10, 10))
def test_an_index_array_loads_exactly_when_every_value_indexes_its_list(good, tmp_path, name,
                                                                        step, robot, value):
    spec = ARRAYS[name]
    path = _changed(good, tmp_path / f"{name}.npz", **{name: _set((step, robot), value)})
    last = len(json.loads(str(_members(good)["header.json"]))[spec.index]) - 1
    if spec.minimum <= value <= last:
        assert load_trace(path)[name][step, robot] == value
    else:
        _refused(path, f"{name}: value {value} at step {step}, robot_{robot}")


# ------------------------------------------------------------------------- the commands
def test_hmrcs_plot_and_render_print_the_one_line(good, tmp_path):
    bad = _changed(good, tmp_path / "run.npz", mode=_set((3, 1), 99))
    code, out, err = run("plot", bad, "--out", tmp_path / "figs")
    assert code == 2 and out == ""
    assert err == (f"hmrcs plot: error: {bad}: mode: value 99 at step 3, robot_1 is not an "
                   "index into mode_names (-1..4)\n")
    assert not (tmp_path / "figs").exists()
    bad = _changed(good, tmp_path / "dt.npz", header={"dt": 0})
    code, out, err = run("render", bad, "--video", tmp_path / "v.gif", "--quiet")
    assert code == 2 and err.count("\n") == 1 and f"{bad}: header field 'dt'" in err
    assert not (tmp_path / "v.gif").exists()


def test_a_video_beyond_the_encoders_frame_rates_is_refused_before_any_frame(tmp_path):
    from hmrcs_marl.eval.figures.video import VIDEO_FPS_RANGE, video_fps

    slow = SC.replace(scenario__sampling_frequency=1e-6, scenario__horizon=1e6)  # dt 1e6 s
    trace = _trace()
    trace = Trace(trace_header(slow, human="ddm", steps=STEPS),
                  {**trace.arrays, "t": np.arange(STEPS + 1) * slow.dt}, trace.events)
    path = save_trace(tmp_path / "slow.npz", trace)
    code, out, err = run("render", path, "--video", tmp_path / "slow.gif", "--quiet")
    assert code == 2 and err == ("hmrcs render: error: video: 1e-06 frames per second (dt = "
                                 "1e+06 s, speed 1), expected 0.1 to 1000: no speed makes a "
                                 "video of so slow a sampling\n")  # (was an OverflowError)
    assert not (tmp_path / "slow.gif").exists()
    lo, hi = VIDEO_FPS_RANGE
    assert video_fps(1 / hi) == pytest.approx(hi) and video_fps(1 / lo) == pytest.approx(lo)
    with pytest.raises(ValueError, match=r"a --speed below 1 slows it"):
        video_fps(1e-6)
    assert video_fps(1e-6, 1e-3) == pytest.approx(1000)


def test_a_trace_of_zeros_compressed_near_deflates_limit_still_loads(tmp_path):
    """Constant arrays deflate about 1028:1, just under DEFLATE_MAX_RATIO: no valid file is
    refused by the size check."""
    steps, T = 2000, 2001
    trace = _trace()
    arrays = {n: np.zeros((T, *a.shape[1:]), dtype=a.dtype) for n, a in trace.arrays.items()}
    arrays["t"] = np.arange(T) * SC.dt
    header = trace_header(SC, human="ddm", steps=steps)
    path = save_trace(tmp_path / "zeros.npz", Trace(header, arrays, []))
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("obstacle_distance.npy")
        assert info.file_size / info.compress_size > 500  # (deflate at its best)
    assert load_trace(path).num_steps == steps
