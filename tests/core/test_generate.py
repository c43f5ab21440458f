"""The scene generator: determinism, validation, traps, paths, the CLI and the shipped fleet_100.

The geometry is checked against oracles written here (a pair-by-pair loop and a linear solve
for segment intersections), not against the generator's own helpers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import re
import shlex
from importlib import resources

import numpy as np
import pytest
from helpers import ROOT
from helpers.cli import run

from hmrcs_marl.config import available_scenarios, load_scenario
from hmrcs_marl.scenarios import GeneratorError, find_traps, generate, generate_scenario
from hmrcs_marl.scenarios.generate import TRAP_SPAN

# a few sizes per kind, the kind's own options beside them (small: each builds in ~0.1 s)
CASES = [
    ("lanes", 1, 0, {}),
    ("lanes", 12, 40, {"trap_rate": 0.5}),
    ("lanes", 40, 120, {"trap_rate": 0.3, "lane_groups": 4}),
    ("warehouse", 1, 0, {}),
    ("warehouse", 8, 150, {"trap_rate": 0.5}),
    ("warehouse", 20, 400, {"trap_rate": 0.3, "shelf_depth": 1}),
    ("clutter", 1, 5, {}),
    ("clutter", 10, 60, {"trap_rate": 0.5}),
    ("clutter", 40, 200, {"trap_rate": 0.3, "path_length": 15.0}),
]
IDS = [f"{k}-{r}r-{m}o" for k, r, m, _ in CASES]


def _paths(sc):
    start = np.array([r.start for r in sc.robots])
    target = np.array([r.target for r in sc.robots])
    return start, target


def _cross(p, q, a, b):
    """Whether segments p→q and a→b meet: solve p + s (q − p) = a + t (b − a)."""
    m = np.array([q - p, a - b]).T
    if abs(np.linalg.det(m)) < 1e-12:  # parallel: meet only if collinear and overlapping
        return False
    s, t = np.linalg.solve(m, a - p)
    return 0 <= s <= 1 and 0 <= t <= 1


def _point_segment(p, a, b):
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def _segment_segment(p, q, a, b):
    if _cross(p, q, a, b):
        return 0.0
    return min(_point_segment(p, a, b), _point_segment(q, a, b), _point_segment(a, p, q),
               _point_segment(b, p, q))


def _oracle_traps(sc):
    """Every (i, j, robot) of obstacle pairs closer than 2·d_safe across a path, one by one."""
    start, target = _paths(sc)
    obstacles = [np.array(o.position) for o in sc.obstacles]
    out = []
    for i, j in itertools.combinations(range(len(obstacles)), 2):
        if np.linalg.norm(obstacles[i] - obstacles[j]) < 2 * sc.safety.d_safe:
            out += [(i, j, r) for r in range(len(start))
                    if _cross(obstacles[i], obstacles[j], start[r], target[r])]
    return out


def _labelled_traps(text):
    """``{K: (robot, [obstacle indices])}`` from the ``# trap K: robots[I]`` comments."""
    labels = {}
    obstacles = [line for line in text.splitlines() if line.startswith("position = ")]
    for index, line in enumerate(obstacles):
        m = re.search(r"# trap (\d+): robots\[(\d+)\]$", line)
        if m:
            labels.setdefault(int(m.group(1)), (int(m.group(2)), []))[1].append(index)
    return labels


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """Each case's text and the scenario the package's loader reads from it as a file."""
    folder = tmp_path_factory.mktemp("scenes")
    out = {}
    for case_id, (kind, robots, obstacles, options) in zip(IDS, CASES):
        text = generate(kind, robots, obstacles, 7, **options)
        path = folder / f"{case_id}.toml"
        path.write_text(text, encoding="utf-8")
        out[case_id] = (text, load_scenario(path))
    return out


# ----------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("kind", ["lanes", "warehouse", "clutter"])
def test_same_seed_same_bytes_other_seed_other_bytes(kind):
    a = generate(kind, 10, 120, 3, trap_rate=0.4)
    assert generate(kind, 10, 120, 3, trap_rate=0.4) == a
    assert generate(kind, 10, 120, 4, trap_rate=0.4) != a


def test_the_generator_leaves_the_global_rng_alone():
    before = np.random.get_state()[1].copy()  # noqa: NPY002 - the legacy global RNG itself
    generate("clutter", 10, 50, 0, trap_rate=0.3)
    assert (np.random.get_state()[1] == before).all()  # noqa: NPY002


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize("case", IDS)
def test_every_kind_validates_at_several_sizes(scenes, case):
    kind, robots, obstacles, options = CASES[IDS.index(case)]
    text, sc = scenes[case]
    assert (len(sc.robots), len(sc.obstacles)) == (robots, obstacles)
    again = generate_scenario(kind, robots, obstacles, 7, **options)
    assert dataclasses.replace(again, source=sc.source) == sc
    # the motion task reaches the target at the horizon, from the start
    for r in sc.robots:
        assert r.motion_offset == r.start
        np.testing.assert_allclose(np.add(r.start, np.multiply(r.motion_velocity, 100.0)),
                                   r.target, atol=1e-6)
        assert np.linalg.norm(r.motion_velocity) <= sc.dynamics.max_speed
    # the header's count of traps, the file's labels and the description agree
    traps = round(options.get("trap_rate", 0.0) * robots)
    assert text.splitlines()[0].endswith(f"with {traps} traps.")
    assert f"{traps} traps" in sc.scenario.description
    assert len(_labelled_traps(text)) == traps


@pytest.mark.parametrize("case", IDS)
def test_traps_are_where_the_docs_say_and_nowhere_else(scenes, case):
    text, sc = scenes[case]
    kind, robots, obstacles, options = CASES[IDS.index(case)]
    start, target = _paths(sc)
    labels = _labelled_traps(text)
    found = _oracle_traps(sc)
    assert found == find_traps(sc)
    # every trap pair (i, j, r) found is a labelled one, and each labelled one is found
    assert sorted(found) == sorted((*sorted(ix), r) for r, ix in labels.values())
    for r, (i, j) in labels.values():
        a, b = np.array(sc.obstacles[i].position), np.array(sc.obstacles[j].position)
        assert abs(np.linalg.norm(a - b) - 3.0) < 2e-3 < 2 * sc.safety.d_safe - 3.0
        centre = (a + b) / 2
        assert _point_segment(centre, start[r], target[r]) < 2e-3
        along = np.dot(centre - start[r], target[r] - start[r]) / np.sum(
            (target[r] - start[r]) ** 2)
        assert TRAP_SPAN[0] - 1e-3 <= along <= TRAP_SPAN[1] + 1e-3
        # across the path: each obstacle 1.5 m from it, so a robot on the path touches neither
        for p in (a, b):
            assert abs(_point_segment(p, start[r], target[r]) - 1.5) < 2e-3


@pytest.mark.parametrize("case", IDS)
def test_paths_do_not_cross_and_obstacles_keep_off_them(scenes, case):
    text, sc = scenes[case]
    start, target = _paths(sc)
    for i, j in itertools.combinations(range(len(start)), 2):
        assert _segment_segment(start[i], target[i], start[j], target[j]) >= 1.2 - 1e-9, (i, j)
    on_own_path = {(i, r) for r, ix in _labelled_traps(text).values() for i in ix}
    for k, o in enumerate(sc.obstacles):
        p = np.array(o.position)
        for r in range(len(start)):
            assert np.linalg.norm(p - start[r]) >= 1.0 - 1e-9
            assert np.linalg.norm(p - target[r]) >= 1.0 - 1e-9
            if (k, r) not in on_own_path:
                assert _point_segment(p, start[r], target[r]) >= 1.0 - 1e-9, (k, r)
        for m in range(k):
            assert np.linalg.norm(p - np.array(sc.obstacles[m].position)) >= 0.6 - 1e-9


@pytest.mark.parametrize(("kind", "options"), [
    ("lanes", {"lane_length": 40.0}),
    ("warehouse", {}),
    ("clutter", {"side": 50.0}),
])
def test_crossing_is_asked_for(kind, options):
    def crossings(sc):
        start, target = _paths(sc)
        return sum(_cross(start[i], target[i], start[j], target[j])
                   for i, j in itertools.combinations(range(len(start)), 2))

    assert crossings(generate_scenario(kind, 12, 150, 0, crossing=True, **options)) > 0
    assert crossings(generate_scenario(kind, 12, 150, 0, **options)) == 0


def test_find_traps_finds_the_papers_two_traps():
    # paper_sim: o3/o7 and o4/o8 (indices 2/6 and 3/7), both on the paper's robot 2
    assert find_traps(load_scenario("paper_sim")) == [(2, 6, 1), (3, 7, 1)]


def test_the_paper_scenarios_are_unchanged_bit_for_bit():
    digest = {name: hashlib.sha256((resources.files("hmrcs_marl.scenarios") / f"{name}.toml")
                                   .read_bytes()).hexdigest()
              for name in ("paper_sim", "paper_experiment")}
    assert digest == {
        "paper_sim": "2623ab734f42fcac8f331a77469155cc109560366c729b8cd500b264c497e16c",
        "paper_experiment": "b9615b8b521c6b4fab83effc8fd02d6b66eb2f16e4241bcae132135ccb9e0e97",
    }


# ----------------------------------------------------------------------------- bad arguments


@pytest.mark.parametrize(("call", "message"), [
    (lambda: generate("lane", 3, 8, 0), r"^kind: expected one of lanes, warehouse, clutter"),
    (lambda: generate("lanes", 0, 8, 0), r"^robots: expected a positive integer, got 0"),
    (lambda: generate("lanes", True, 8, 0), r"^robots: expected a positive integer"),
    (lambda: generate("lanes", 3, -1, 0), r"^obstacles: expected a non-negative integer"),
    (lambda: generate("lanes", 3, 8, 1.5), r"^seed: expected a non-negative integer"),
    (lambda: generate("lanes", 3, 8, 0, lane_spcing=4.0),
     r"^lane_spcing: not an option of kind lanes \(its options: name, .*lane_spacing"),
    (lambda: generate("lanes", 3, 8, 0, aisle_width=5.0), r"^aisle_width: not an option"),
    (lambda: generate("lanes", 3, 8, 0, trap_rate=1.5), r"^trap_rate: must be a probability"),
    (lambda: generate("lanes", 3, 8, 0, lane_spacing="wide"), r"^lane_spacing: expected a num"),
    (lambda: generate("lanes", 3, 8, 0, trap_gap=4.0),
     r"^trap_gap: expected more than 1 m .* less than 3\.6 m"),
    (lambda: generate("lanes", 3, 8, 0, endpoint_clearance=0.1),
     r"^endpoint_clearance: expected at least robot_radius \+ obstacle_radius = 0\.5"),
    (lambda: generate("lanes", 3, 8, 0, name="my scene"), r"^name: expected letters"),
    (lambda: generate("lanes", 3, 8, 0, observation_layout="k_nearest"),
     r"^observation_layout: expected one of paper, nearest, got 'k_nearest'"),
    (lambda: generate("lanes", 10, 8, 0, trap_rate=0.5),
     r"^obstacles: 5 traps .* need 10 obstacles, got 8"),
    (lambda: generate("lanes", 3, 8, 0, lane_length=150.0),
     r"^lane_length: a 150 m path in the 100 s horizon needs 1\.5 m/s"),
    (lambda: generate("lanes", 1, 600, 0), r"^obstacles: placed only \d+ of 600 obstacles"),
    (lambda: generate("warehouse", 3, 8, 0, aisle_width=3.0),
     r"^aisle_width: expected at least 2·d_safe = 3\.6 m"),
    (lambda: generate("warehouse", 100, 50, 0), r"^robots: 100 robots share \d+ aisles"),
    (lambda: generate("clutter", 50, 8, 0, side=25.0), r"^robots: placed only \d+ of 50 paths"),
    (lambda: generate("lanes", 60, 60, 0, crossing=True),
     r"^lane_length: 30 \+x lanes in a 30 m field are 1 m apart, less than path_gap = 1\.2"),
])
def test_bad_arguments_name_themselves(call, message):
    with pytest.raises(GeneratorError, match=message):
        call()
    assert issubclass(GeneratorError, ValueError)


# ----------------------------------------------------------------------------- the CLI


def test_hmrcs_scenarios_lists_bare_and_with_list():
    for argv in (["scenarios"], ["scenarios", "list"]):
        code, out, _ = run(*argv)
        assert code == 0 and out.split() == available_scenarios()
    assert "fleet_100" in available_scenarios()


def test_cli_writes_refuses_without_force_and_replaces_with_it(tmp_path):
    out = tmp_path / "w.toml"
    argv = ["scenarios", "generate", "--kind", "warehouse", "--robots", "6", "--obstacles",
            "80", "--seed", "2", "--trap-rate", "0.5", "--crossing", "--out", out]
    code, text, err = run(*argv)
    assert code == 0, err
    assert "w, warehouse: 6 robots, 80 obstacles, 3 traps" in text
    first = out.read_bytes()
    assert first.decode() == generate("warehouse", 6, 80, 2, trap_rate=0.5, crossing=True,
                                      name="w")
    assert load_scenario(out).name == "w"  # the name defaults to the file's
    code, _, err = run(*argv[:-2], "--seed", "3", "--out", out)
    assert code == 2 and err == (f"hmrcs scenarios: error: {out}: scenario file exists; pass "
                                 "--force to replace it\n")
    assert out.read_bytes() == first
    code, _, err = run(*argv[:-2], "--seed", "3", "--out", out, "--force")
    assert code == 0, err
    assert out.read_bytes() != first
    assert [p.name for p in tmp_path.iterdir()] == ["w.toml"]  # no temp file left


@pytest.mark.parametrize(("extra", "message"), [
    (["--aisle-width", "5", "--out", "x.toml"],
     "--aisle-width: an option of kind warehouse, not of lanes (its options: name,"),
    (["--trap-rate", "1.5", "--out", "x.toml"], "trap_rate: must be a probability in [0, 1]"),
    (["--out", "x.txt"], "--out: expected a .toml file, got x.txt"),
    (["--out", "no_such_folder/x.toml"], "no such folder"),
])
def test_cli_errors_are_one_line(tmp_path, monkeypatch, extra, message):
    monkeypatch.chdir(tmp_path)
    code, _, err = run("scenarios", "generate", "--kind", "lanes", "--robots", "3",
                       "--obstacles", "8", "--seed", "0", *extra)
    assert code == 2 and err.startswith("hmrcs scenarios: error: ") and message in err
    assert err.count("\n") == 1
    assert not (tmp_path / "x.toml").exists()


def test_cli_usage_errors_exit_2():
    code, _, err = run("scenarios", "generate", "--kind", "hexagon", "--robots", "3",
                       "--obstacles", "8", "--seed", "0", "--out", "x.toml")
    assert code == 2 and "invalid choice: 'hexagon'" in err


# ----------------------------------------------------------------------------- fleet_100


def _fleet_text():
    return (resources.files("hmrcs_marl.scenarios") / "fleet_100.toml").read_text("utf-8")


@pytest.mark.parametrize("package, name", [
    ("hmrcs_marl.scenarios", "fleet_100.toml"),
    ("hmrcs_marl.checkpoints", "lanes_training.toml"),  # the any-scene PPO's training scene
])
def test_a_shipped_generated_scene_regenerates_byte_for_byte_from_its_header(tmp_path, package,
                                                                           name):
    text = (resources.files(package) / name).read_text("utf-8")
    (command,) = [line[4:] for line in text.splitlines()[:6] if line.startswith("#   hmrcs ")]
    argv = shlex.split(command)[1:]  # without "hmrcs"
    assert argv[-2:] == ["--out", name]
    code, _, err = run(*argv[:-1], tmp_path / name)
    assert code == 0, err
    assert (tmp_path / name).read_bytes() == text.encode("utf-8")


def test_fleet_100_has_the_documented_size_and_traps():
    sc = load_scenario("fleet_100")
    assert (len(sc.robots), len(sc.obstacles)) == (100, 300)
    traps = find_traps(sc)
    assert len(traps) == 30 and len({r for _, _, r in traps}) == 30
    assert _fleet_text().splitlines()[0] == (
        "# fleet_100: a generated lanes scene, 100 robots and 300 obstacles with 30 traps.")


def test_fleet_100_steps_in_hmrcs_v0_and_the_vector_env():
    from hmrcs_marl.envs import hmrcs_v0
    from hmrcs_marl.envs.vector import HMRCSVectorEnv

    env = hmrcs_v0.parallel_env(scenario="fleet_100", max_cycles=5)
    obs, _ = env.reset(seed=0)
    assert len(env.agents) == 100
    # fleet_100 ships the nearest layout (8 obstacles, 4 robots: 61 values), so "auto" takes
    # the spatial index
    assert obs["robot_99"].shape == (61,) and env.engine.world.index == "grid"
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({a: 0 for a in env.agents})
        assert all(env.observation_space(a).contains(obs[a]) for a in obs)
    assert env.state().shape == env.state_space.shape
    vec = HMRCSVectorEnv(2, scenario="fleet_100", max_cycles=5, auto_reset=False)
    obs, _ = vec.reset(seed=0)
    for _ in range(5):
        obs, rewards, terminated, truncated, _ = vec.step(np.zeros((2, 100), dtype=np.int64))
    assert obs.shape == (2, 100, 61) and rewards.shape == (2, 100) and truncated.all()
    assert vec.single_observation_space.contains(obs[1, 99])


def test_hmrcs_scenarios_draw_writes_a_png_and_refuses_to_overwrite(tmp_path):
    scene = tmp_path / "small.toml"
    scene.write_text(generate("lanes", 4, 12, 0, trap_rate=0.5), encoding="utf-8")
    png = tmp_path / "small.png"
    code, out, err = run("scenarios", "draw", scene, "--out", png)
    assert code == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first = png.read_bytes()
    code, _, err = run("scenarios", "draw", "paper_sim", "--out", png)
    assert code == 2 and "figure file exists; pass --force" in err and png.read_bytes() == first
    code, _, err = run("scenarios", "draw", "paper_sim", "--out", png, "--force")
    assert code == 0 and png.read_bytes() != first
    code, _, err = run("scenarios", "draw", scene, "--out", tmp_path / "small.txt")
    assert code == 2 and "--out: expected a .png file" in err


def test_docs_fleet_lists_every_option_and_kind():

    from hmrcs_marl.scenarios.generate import KINDS

    text = (ROOT / "docs" / "fleet.md").read_text("utf-8")
    for kind, cls in KINDS.items():
        assert f"| `{kind}` |" in text, kind
        for f in dataclasses.fields(cls):
            assert re.search(rf"\| `{f.name}` \| {re.escape(str(f.default).lower())}", text) or (
                f.name == "name" and "| `name` |" in text), f.name


# ----------------------------------------------------------------------------- limits


@pytest.mark.parametrize("kind", ["lanes", "clutter", "warehouse"])
def test_counts_beyond_the_limits_are_refused_at_once_by_name(kind):
    from hmrcs_marl.scenarios.generate import MAX_OBSTACLES, MAX_ROBOTS

    with pytest.raises(GeneratorError, match=rf"^robots: expected at most {MAX_ROBOTS} \(the "
                                             r"generator's limit, MAX_ROBOTS\), got 10000000$"):
        generate(kind, 10_000_000, 0, 0)
    with pytest.raises(GeneratorError, match=rf"^obstacles: expected at most {MAX_OBSTACLES} "
                                             r"\(the generator's limit, MAX_OBSTACLES\)"):
        generate(kind, 3, 10_000_000, 0)
    with pytest.raises(GeneratorError, match=r"^obstacles: expected at most"):
        generate(kind, 3, MAX_OBSTACLES + 1, 0)


def test_a_warehouse_block_beyond_the_obstacle_limit_is_refused_before_it_is_built():
    with pytest.raises(GeneratorError, match=r"^shelf_length: a block of 100000 x 100000 "
                                             r"obstacles holds more than the generator's limit"):
        generate("warehouse", 3, 8, 0, shelf_length=100_000, shelf_depth=100_000)


@pytest.mark.parametrize(("kind", "flag", "value"), [
    ("lanes", "--robots", "10000000"), ("clutter", "--robots", "10000000"),
    ("lanes", "--obstacles", "10000000"), ("clutter", "--obstacles", "10000000"),
])
def test_cli_caps_robots_and_obstacles_naming_the_flag_and_the_limit(tmp_path, kind, flag,
                                                                     value):
    from hmrcs_marl.scenarios.generate import MAX_OBSTACLES, MAX_ROBOTS

    counts = {"--robots": "3", "--obstacles": "8", flag: value}
    out = tmp_path / "big.toml"
    code, text, err = run("scenarios", "generate", "--kind", kind, *itertools.chain(
        *counts.items()), "--seed", "0", "--out", out)
    limit = MAX_ROBOTS if flag == "--robots" else MAX_OBSTACLES
    assert code == 2 and text == ""
    assert err == (f"hmrcs scenarios: error: {flag}: expected at most {limit} (the generator's "
                   f"limit, MAX_{flag[2:].upper()}), got {value}\n")
    assert not out.exists()


def test_cli_help_gives_the_limits():
    from hmrcs_marl.scenarios.generate import MAX_OBSTACLES, MAX_ROBOTS

    code, text, _ = run("scenarios", "generate", "--help")
    text = " ".join(text.split())  # (argparse wraps the help)
    assert code == 0 and f"(1 to {MAX_ROBOTS})" in text and f"(0 to {MAX_OBSTACLES})" in text
