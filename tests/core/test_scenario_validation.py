"""Scenario files a robot cannot run in, and files that cannot be read, are refused by name."""

import hashlib
import json
import math
import os

import numpy as np
import pytest

from hmrcs_marl.config import ScenarioError, load_scenario, scenario_from_dict

# sha256 of json.dumps(load_scenario(name).to_dict(), sort_keys=True), taken before the
# validation rules below were added: json writes floats by repr, so equal hashes mean
# bit-identical values.
PAPER_HASHES = {
    "paper_sim": "701a205694849cb5cc7570629eeacbfce471f4cc431ab171142d69c0f9286e6d",
    "paper_experiment": "b703ad2795783c31300b1cfea0a41cf1711f1e3b274d9cd7a6f27de4747f2953",
}


def _paper_sim() -> dict:
    return load_scenario("paper_sim").to_dict()


def _load(raw: dict):
    return scenario_from_dict(raw, source="s.toml")


@pytest.mark.parametrize("name", sorted(PAPER_HASHES))
def test_paper_scenarios_load_bit_identical(name):
    d = load_scenario(name).to_dict()
    # sections added later hold their defaults (the paper's setting); the rest is pinned
    assert d.pop("operators") == {"count": 0, "policy": "fifo", "min_intervention_time": 0.0}
    assert d.pop("observation") == {"layout": "paper", "nearest_obstacles": 8,
                                    "nearest_robots": 4}
    assert d["sensing"].pop("index") == "auto"
    assert d["episode"].pop("hard_reset_time") == 0.0
    assert hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest() == PAPER_HASHES[name]


# ----------------------------------------------------------------------------- reading files


def _paper_sim_text() -> str:
    from importlib import resources

    return (resources.files("hmrcs_marl.scenarios") / "paper_sim.toml").read_text("utf-8")


def test_a_utf16_file_is_refused_by_name(tmp_path):
    p = tmp_path / "wide.toml"
    p.write_text(_paper_sim_text(), encoding="utf-16")
    with pytest.raises(ScenarioError, match=r"wide\.toml: not a UTF-8 text file"):
        load_scenario(p)


def test_a_binary_file_is_refused_by_name(tmp_path):
    p = tmp_path / "blob.toml"
    p.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ScenarioError, match=r"blob\.toml: not a UTF-8 text file"):
        load_scenario(p)


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_text(_paper_sim_text(), encoding="utf-8-sig")
    assert load_scenario(p).to_dict() == _paper_sim()


def test_a_directory_is_refused_with_the_reason(tmp_path):
    d = tmp_path / "folder.toml"
    d.mkdir()
    with pytest.raises(ScenarioError, match=r"folder\.toml: cannot read: is a directory"):
        load_scenario(d)
    (tmp_path / "plain").mkdir()  # no .toml suffix, not a shipped name
    with pytest.raises(ScenarioError, match=r"plain: cannot read: is a directory"):
        load_scenario(tmp_path / "plain")


def test_a_folder_named_like_a_shipped_scenario_does_not_hide_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper_sim").mkdir()  # e.g. `hmrcs train --out paper_sim`
    assert load_scenario("paper_sim").to_dict() == _paper_sim()


def test_an_unreadable_file_is_refused_with_the_reason(tmp_path):
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)  # reading it fails with ELOOP, as root too
    with pytest.raises(ScenarioError, match=r"loop\.toml: cannot read: .*symbolic links"):
        load_scenario(loop)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="root reads a file whatever its mode")
def test_a_file_without_read_permission_is_refused_with_the_reason(tmp_path):
    p = tmp_path / "locked.toml"
    p.write_text(_paper_sim_text())
    p.chmod(0)
    with pytest.raises(ScenarioError, match=r"locked\.toml: cannot read: permission denied"):
        load_scenario(p)


# ----------------------------------------------------------------------------- geometry


def test_a_robot_starting_inside_an_obstacle_is_refused():
    d = _paper_sim()
    d["robots"][1]["start"] = [8.6, 6.2]  # 0.2 m from obstacles[2] at (8.8, 6.2); 0.5 collides
    with pytest.raises(ScenarioError, match=r"s\.toml: robots\[1\]\.start: inside obstacles\[2\] "
                                            r"\(distance 0\.2 m < robot_radius \+ "
                                            r"obstacle_radius = 0\.5 m\)"):
        _load(d)


def test_contact_at_exactly_the_collision_distance_is_allowed():
    """The world collides at ``distance < r_robot + r_obstacle``; the check uses the same."""
    d = _paper_sim()
    d["safety"].update(robot_radius=0.25, obstacle_radius=0.25)
    d["obstacles"] = [{"position": [0.5, 0.0], "newly_detected": False}]
    d["robots"][0]["start"] = [0.0, 0.0]
    assert _load(d).robots[0].start == (0.0, 0.0)
    d["robots"][0]["start"] = [0.0625, 0.0]
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.start: inside obstacles\[0\]"):
        _load(d)


def test_a_newly_detected_obstacle_counts_too():
    d = _paper_sim()
    d["robots"][0]["start"] = [8.8, 9.0]  # obstacles[6], newly detected, at (8.8, 9.2)
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.start: inside obstacles\[6\]"):
        _load(d)


def test_a_robot_starting_on_another_robot_is_refused():
    d = _paper_sim()
    d["robots"][2]["start"] = [5.0, 6.3]  # 0.3 m from robots[1]; 2 x 0.2 m collides
    with pytest.raises(ScenarioError, match=r"s\.toml: robots\[2\]\.start: on robots\[1\] "
                                            r"\(distance 0\.3 m < 2 · robot_radius = 0\.4 m\)"):
        _load(d)


def test_the_same_obstacle_listed_twice_is_refused():
    d = _paper_sim()
    d["obstacles"].append({"position": [21.0, 13.5], "newly_detected": True})  # = obstacles[3]
    with pytest.raises(ScenarioError, match=r"s\.toml: obstacles\[8\]\.position: the same as "
                                            r"obstacles\[3\] \(21\.0, 13\.5\)"):
        _load(d)


def test_overlapping_but_distinct_obstacles_are_kept():
    d = _paper_sim()
    d["obstacles"].append({"position": [21.0, 13.6], "newly_detected": False})  # a wall
    assert len(_load(d).obstacles) == 9


# ----------------------------------------------------------------------------- time


@pytest.mark.parametrize(("horizon", "frequency"), [(0.01, 20.0), (1.0, 0.4), (0.02, 20.0)])
def test_a_horizon_shorter_than_one_step_is_refused(horizon, frequency):
    d = _paper_sim()
    d["scenario"].update(horizon=horizon, sampling_frequency=frequency)
    with pytest.raises(ScenarioError, match=r"s\.toml: scenario\.horizon: .* gives 0 steps "
                                            r"at scenario\.sampling_frequency"):
        _load(d)


def test_one_step_is_enough():
    d = _paper_sim()
    d["scenario"].update(horizon=0.05, sampling_frequency=20.0)
    assert _load(d).num_steps == 1


# ----------------------------------------------------------------------------- magnitudes


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("robots", "start", [1e308, 0.0], r"robots\[0\]\.start\[0\]: must be within ±1e\+06"),
        ("robots", "target", [0.0, -2e6], r"robots\[0\]\.target\[1\]: must be within ±1e\+06"),
        ("robots", "motion_velocity", [1e308, 0.0], r"robots\[0\]\.motion_velocity\[0\]"),
        ("obstacles", "position", [0.0, 1e300], r"obstacles\[0\]\.position\[1\]"),
        ("gains", "motion", 1e308, r"gains\.motion: must be within ±1e\+06"),
        ("safety", "obstacle_radius", 1e308, r"safety\.obstacle_radius: must be within"),
        ("uwb", "noise_std", 1e200, r"uwb\.noise_std: must be within"),  # noise² = inf
        ("reward", "tracking_scale", 1e308, r"reward\.tracking_scale"),
        ("scenario", "sampling_frequency", 1e308, r"scenario\.sampling_frequency"),
        ("scenario", "sampling_frequency", 1e-310, r"scenario\.sampling_frequency: must be "
                                                   r"at least 1e-06"),  # Δt = 1/F = inf
        ("potential", "influence_radius", 1e-320, r"potential\.influence_radius: must be at "
                                                  r"least 1e-06"),  # 1/d_o = inf
        ("safety", "max_obstacle_rows", 10**18, r"safety\.max_obstacle_rows: must be within"),
    ],
)
def test_magnitudes_that_overflow_are_refused_with_the_limit(section, key, value, message):
    d = _paper_sim()
    if section in ("robots", "obstacles"):
        d[section][0][key] = value
    else:
        d[section][key] = value
    with pytest.raises(ScenarioError, match=r"s\.toml: " + message):
        _load(d)


def test_the_limits_themselves_are_accepted_and_stay_finite():
    d = _paper_sim()
    d["scenario"].update(sampling_frequency=1e6, horizon=1e-6)  # one step
    d["gains"]["motion"] = 1e6
    d["potential"]["influence_radius"] = 1e-6
    d["robots"][0]["start"] = [-1e6, 1e6]
    d["dynamics"]["speed_lag"] = 1e-6
    sc = _load(d)
    assert sc.num_steps == 1 and math.isfinite(sc.dt)
    assert np.isfinite(np.float32(sc.robots[0].start[0] * sc.gains.motion))


# ----------------------------------------------------------------------------- large scenarios


def _large(num_robots: int = 100, num_obstacles: int = 20_000) -> dict:
    d = _paper_sim()
    rng = np.random.default_rng(0)
    d["robots"] = [{"start": [2.0 * i, -5.0], "target": [2.0 * i, 1000.0],
                    "motion_offset": [2.0 * i, -5.0], "motion_velocity": [0.0, 1.0]}
                   for i in range(num_robots)]
    xy = rng.uniform(0.0, 1000.0, (num_obstacles, 2))  # every robot starts at y = -5
    d["obstacles"] = [{"position": [float(x), float(y)], "newly_detected": bool(i % 7 == 0)}
                      for i, (x, y) in enumerate(xy)]
    return d


def test_100_robots_and_20000_obstacles_load():
    """(Validated in numpy: a pairwise loop in Python would make this test take minutes.
    No timer is asserted: a loaded CI machine's speed is not the package's behaviour.)"""
    sc = _load(_large())
    assert (len(sc.robots), len(sc.obstacles)) == (100, 20_000)
    assert sum(o.newly_detected for o in sc.obstacles) == len(range(0, 20_000, 7))


def test_large_scenarios_name_the_right_pair():
    d = _large()
    d["obstacles"][12_345]["position"] = [2.0 * 57 + 0.1, -5.0]  # on robots[57]
    with pytest.raises(ScenarioError, match=r"robots\[57\]\.start: inside obstacles\[12345\]"):
        _load(d)
    d = _large()
    d["obstacles"][19_999]["position"] = list(d["obstacles"][4_321]["position"])
    with pytest.raises(ScenarioError, match=r"obstacles\[19999\]\.position: the same as "
                                            r"obstacles\[4321\]"):
        _load(d)
    d = _large()
    d["robots"][99]["start"] = [2.0 * 3, -5.3]  # 0.3 m from robots[3]
    with pytest.raises(ScenarioError, match=r"robots\[99\]\.start: on robots\[3\]"):
        _load(d)


def test_numpy_scalars_are_numbers_and_numpy_bools_are_not():
    # np.float32 was refused as "expected a number" while np.float64 (a float subclass) passed
    sc = load_scenario("paper_sim")
    out = sc.replace(safety__d_safe=np.float32(2.0), safety__max_obstacle_rows=np.int64(3))
    assert out.safety.d_safe == 2.0 and type(out.safety.d_safe) is float
    assert out.safety.max_obstacle_rows == 3 and type(out.safety.max_obstacle_rows) is int
    with pytest.raises(ScenarioError, match="safety.max_obstacle_rows: expected an integer"):
        sc.replace(safety__max_obstacle_rows=np.bool_(True))
    with pytest.raises(ScenarioError, match="safety.d_safe: expected a number"):
        sc.replace(safety__d_safe=np.bool_(True))
