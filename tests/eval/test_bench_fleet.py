"""``hmrcs bench fleet``: the quick run measures every size, its ratios and its goal check come
from the measured numbers, and the command line prints the table and the JSON."""

import json
import math
import statistics

import pytest
from helpers.cli import run

from hmrcs_marl.eval.bench import fleet as bench_fleet
from hmrcs_marl.eval.bench.fleet import FULL, GOAL_RATIO, GOAL_SIZES, QUICK, Point


@pytest.fixture(scope="module")
def quick():
    return bench_fleet.bench_fleet(QUICK, rounds=bench_fleet.QUICK_ROUNDS)


def test_the_quick_run_measures_every_size(quick):
    got = [(p["curve"], p["scene"], p["robots"], p["obstacles"], p["worlds"], p["steps"])
           for p in quick["points"]]
    assert got == [(p.curve, p.name, p.robots, p.obstacles, p.worlds, p.steps) for p in QUICK]
    for p in quick["points"]:
        assert len(p["us_rounds"]) == len(p["us_cpu_rounds"]) == bench_fleet.QUICK_ROUNDS
        assert all(math.isfinite(u) and u > 0 for u in p["us_rounds"] + p["us_cpu_rounds"])
        assert math.isfinite(p["ratio"]) and p["ratio"] > 0, p
        assert math.isfinite(p["ratio_cpu"]) and p["ratio_cpu"] > 0, p
        assert 0.0 <= p["alive_at_end"] <= 1.0
    assert quick["reference"] == "paper_sim"
    # the generated and tiled scenes have the fixed-size nearest layout (paper_sim: the
    # paper's, 21 values), and auto gives the grid to those where it spares each robot enough
    # candidates (hmrcs_marl._neighbours.auto_index), each measured with the other index too
    sizes = {p["scene"]: p["observation_size"] for p in quick["points"]}
    assert sizes["paper_sim"] == 21 and sizes["lanes_100x300"] == sizes["lanes_10x30"] == 61
    index = {p["scene"]: p["index"] for p in quick["points"]}
    assert index == {"paper_sim": "dense", "lanes_10x30": "dense", "lanes_100x300": "grid",
                     "clutter_3x80": "dense", "paper_tiled_33x88": "grid"}
    assert sizes["paper_tiled_33x88"] == 61
    for p in quick["points"]:  # each generated scene with the other index too
        if p["scene"] == "paper_sim":
            assert p["other_us"] is None and p["grid_over_dense"] is None
            continue
        assert p["other_index"] == {"grid": "dense", "dense": "grid"}[p["index"]]
        assert p["other_us"] > 0 and p["grid_over_dense"] > 0
        grid, dense = ((p["us"], p["other_us"]) if p["index"] == "grid"
                       else (p["other_us"], p["us"]))
        assert 0.2 < p["grid_over_dense"] / (grid / dense) < 5  # (a median of round ratios)


def test_ratios_and_the_goal_come_from_the_measured_rounds(quick):
    rows = quick["points"]
    ref = next(p for p in rows if p["curve"] == "paper")
    assert ref["ratio"] == 1.0 and ref["ratio_cpu"] == 1.0
    for p in rows:  # the median of the per-round ratios to the paper scene
        per_round = [u / r for u, r in zip(p["us_rounds"], ref["us_rounds"])]
        assert p["ratio"] == pytest.approx(statistics.median(per_round))
    goal = quick["goal"]
    assert goal["max_ratio"] == GOAL_RATIO
    measured = [(p["robots"], p["obstacles"], p["ratio"]) for p in rows
                if p["curve"] == "robots" and (p["robots"], p["obstacles"]) in GOAL_SIZES]
    assert measured, "the quick run holds the goal's 100 / 300 point"
    assert [(c["robots"], c["obstacles"], c["ratio"]) for c in goal["checks"]] == measured
    assert [c["met"] for c in goal["checks"]] == [r <= GOAL_RATIO for *_, r in measured]
    assert goal["met"] == all(r <= GOAL_RATIO for *_, r in measured)
    assert goal["complete"] is False  # no 1 000 / 3 000 in the quick run


def test_goal_check_fails_a_ratio_above_the_goal():
    rows = [{"curve": "robots", "robots": r, "obstacles": o, "ratio": x, "ratio_cpu": x}
            for (r, o), x in zip(GOAL_SIZES, (1.5, 2.5))]
    goal = bench_fleet.goal_check(rows)
    assert [c["met"] for c in goal["checks"]] == [True, False]
    assert goal["met"] is False and goal["complete"] is True


def test_the_vmas_peer_runs_beside_the_paper_scene_and_the_robots_curve(quick):
    peers = {r["agents"]: r for r in quick["vmas"]}
    for p in QUICK:
        if p.vmas_worlds:
            row = peers[p.robots]
            assert row["worlds"] == p.vmas_worlds and math.isfinite(row["us"]) and row["us"] > 0
            ours = next(q for q in quick["points"] if q["robots"] == p.robots
                        and q["curve"] != "obstacles")
            assert row["vmas_over_hmrcs"] == pytest.approx(row["us"] / ours["us"])
    assert peers[100]["us"] is None and "not run" in peers[100]["skipped"]


def test_the_full_run_covers_the_goal_and_both_curves():
    sizes = {(p.curve, p.robots, p.obstacles) for p in FULL}
    assert ("paper", 3, 8) in sizes
    assert all(("robots", r, o) in sizes for r, o in GOAL_SIZES)
    assert {o for c, r, o in sizes if c == "obstacles" and r == 3} == {8, 80, 800}
    assert all(p.steps * p.worlds * p.robots >= bench_fleet.WORK for p in FULL)


def test_a_scene_that_is_not_the_size_asked_is_refused():
    with pytest.raises(ValueError, match="expected exactly one point of curve 'paper'"):
        bench_fleet.bench_fleet((Point("robots", "lanes", 10, 30, 1, 1),), rounds=1)
    with pytest.raises(ValueError, match="paper_sim: the scene has 3 robots and 8 obstacles, "
                                         "expected 4 and 8"):
        bench_fleet.bench_fleet((Point("paper", "paper_sim", 4, 8, 1, 1),), rounds=1)


def test_the_command_prints_the_table_and_the_json():
    code, text, err = run("bench", "fleet", "--quick")
    assert code == 0, err
    for part in ("paper_sim", "lanes_100x300", "clutter_3x80", "VMAS navigation",
                 "goal at 100 robots / 300 obstacles: ratio"):
        assert part in text, text
    code, text, err = run("bench", "fleet", "--quick", "--json", "--steps", "2")
    assert code == 0, err
    result = json.loads(text)
    assert result["quick"] is True and [p["steps"] for p in result["points"]] == [2] * len(QUICK)
    assert result["goal"]["checks"][0]["robots"] == 100


def test_the_command_draws_the_curves_and_refuses_to_overwrite(tmp_path):
    png = tmp_path / "fleet.png"
    code, _, err = run("bench", "fleet", "--quick", "--steps", "2", "--plot", png)
    assert code == 0, err
    first = png.read_bytes()
    assert first[:8] == b"\x89PNG\r\n\x1a\n"
    code, _, err = run("bench", "fleet", "--quick", "--steps", "2", "--plot", png)
    assert code == 2 and "figure file exists; pass --force" in err and png.read_bytes() == first
    code, _, err = run("bench", "fleet", "--quick", "--steps", "2", "--plot", png, "--force")
    assert code == 0, err


def test_bad_flags_are_one_line():
    code, _, err = run("bench", "fleet", "--steps", "-1")
    assert code == 2 and "--steps" in err
    code, _, err = run("bench", "env", "--json")
    assert code == 2 and err.strip() == "hmrcs bench: error: --json: only with hmrcs bench fleet"
