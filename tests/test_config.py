"""Scenario loading, validation and overrides."""

import pytest

from hmrcs_marl.config import ScenarioError, available_scenarios, load_scenario


def test_shipped_scenarios_carry_the_paper_numbers():
    assert available_scenarios() == ["paper_experiment", "paper_sim"]
    sim = load_scenario("paper_sim")
    assert sim.scenario.sampling_frequency == 20.0
    assert (sim.gains.obstacle, sim.gains.motion, sim.safety.d_safe) == (5.0, 0.4, 1.8)
    assert sim.decision.threshold == 4.0 and sim.reward.k_r == 0.4
    assert [r.start for r in sim.robots] == [(1.0, 8.0), (5.0, 6.0), (4.0, 1.0)]
    assert [o.position for o in sim.obstacles if o.newly_detected] == [(8.8, 9.2), (21.0, 16.5)]
    assert sim.order_names == ("MT", "OT", "WT")
    assert sim.mode_names == ("MT", "OT", "WT", "HT", "KT")
    assert not sim.uwb.enabled
    exp = load_scenario("paper_experiment")
    assert exp.decision.threshold == 1.48 and exp.uwb.enabled
    assert [r.motion_velocity for r in exp.robots] == [(0.1, 0.0)] * 3


def test_replace_revalidates_and_never_mutates():
    sim = load_scenario("paper_sim")
    new = sim.replace(safety__d_safe=2.0, gains={"motion": 0.5})
    assert new.safety.d_safe == 2.0 and new.gains.motion == 0.5
    assert sim.safety.d_safe == 1.8 and sim.gains.motion == 0.4
    with pytest.raises(ScenarioError, match=r"safety\.d_safe: must be > 0"):
        sim.replace(safety__d_safe=-1.0)
    with pytest.raises(ScenarioError, match="unknown section 'nope'"):
        sim.replace(nope__x=1)
    with pytest.raises(AttributeError):
        sim.safety.d_safe = 3.0  # frozen


def _write(tmp_path, text):
    from importlib import resources

    src = (resources.files("hmrcs_marl.scenarios") / "paper_sim.toml").read_text()
    p = tmp_path / "bad.toml"
    p.write_text(text(src))
    return p


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.replace("d_safe = 1.8 ", "d_safe = 1.8\nd_saef = 2.0 "),
         r"bad\.toml: safety: unknown key\(s\) d_saef"),
        (lambda s: s.replace("motion = 0.4 ", 'motion = "fast" '),
         r"bad\.toml: gains\.motion: expected a number"),
        (lambda s: s.replace("obstacle = 5.0 ", "obstacle = 0.0 "),
         r"bad\.toml: gains\.obstacle: must be > 0"),
        (lambda s: s.replace("obstacle_radius = 0.3 ", "obstacle_radius = -0.3 "),
         r"bad\.toml: safety\.obstacle_radius: must be > 0"),
        (lambda s: s.replace('OT = ["obstacle", "motion"]', 'OT = ["obstacle", "moton"]'),
         r"bad\.toml: orders\.OT: unknown task 'moton'"),
        (lambda s: s.replace('WT = ["obstacle", "hold"]', "WT = []"),
         r"bad\.toml: orders\.WT: expected a non-empty list"),
        (lambda s: s.replace("start = [1.0, 8.0]", "start = [1.0]"),
         r"bad\.toml: robots\[0\]\.start: expected a list of 2 numbers"),
        (lambda s: s.replace("enabled = false ", "enabled = 1 "),
         r"bad\.toml: uwb\.enabled: expected true/false"),
        (lambda s: s.replace("dropout_rate = 0.0", "dropout_rate = 1.5"),
         r"bad\.toml: uwb\.dropout_rate: must be a probability"),
        (lambda s: s + "\n[extras]\nx = 1\n", r"bad\.toml: unknown section\(s\) extras"),
        (lambda s: s.replace("[scenario]", "[scenario\n"), r"bad\.toml: not valid TOML"),
        (lambda s: s.replace('help_orders = ["WT"]', 'help_orders = ["XT"]'),
         r"bad\.toml: help_orders"),
    ],
)
def test_bad_scenario_files_name_file_and_field(tmp_path, edit, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario(_write(tmp_path, edit))


def test_unknown_scenario_name_lists_the_shipped_ones(tmp_path):
    with pytest.raises(ScenarioError, match="unknown scenario 'paper_simm'.*paper_sim"):
        load_scenario("paper_simm")
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.toml")


def test_to_dict_round_trips():
    from hmrcs_marl.config import scenario_from_dict

    for name in available_scenarios():
        sc = load_scenario(name)
        again = scenario_from_dict(sc.to_dict(), source=sc.source)
        assert again == sc
