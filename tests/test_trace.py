"""Episode traces: the file format (round trip, version, validation), recording (same
trajectory with and without, the events), the vector env's traced worlds, the CLI."""

import io
import json

import numpy as np
import pytest

from hmrcs_marl import load_scenario
from hmrcs_marl.eval.trace import (
    ARRAYS,
    TRACE_VERSION,
    Trace,
    TraceError,
    TraceVersionError,
    load_trace,
    save_trace,
    trace_header,
)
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
