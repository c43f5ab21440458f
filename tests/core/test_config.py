"""Scenario loading, validation and overrides."""

import dataclasses
import re
from importlib import resources

import pytest
from helpers.scenes import shipped_text, write_text

from hmrcs_marl.config import (
    SECTIONS,
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
    tomllib,  # tomllib, or tomli before Python 3.11
)


def test_shipped_scenarios_carry_the_paper_numbers():
    assert available_scenarios() == ["fleet_100", "paper_experiment", "paper_sim"]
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
    return write_text(tmp_path, text(shipped_text("paper_sim")), "bad.toml")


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


# ----------------------------------------------------------------------------- one default each


def _shipped_lines(name):
    """``(line number, section, key, value, comment)`` of each ``key = value  # comment`` line."""
    text = (resources.files("hmrcs_marl.scenarios") / f"{name}.toml").read_text("utf-8")
    section = None
    for number, line in enumerate(text.splitlines(), 1):
        header = re.match(r"\s*\[\[?([A-Za-z_]+)\]\]?", line)
        if header:
            section = header.group(1)
            continue
        m = re.match(r"\s*([A-Za-z_]+)\s*=\s*(.*?)\s*(?:#\s*(.*))?$", line)
        if m:
            key, value, comment = m.groups()
            value = tomllib.loads(f"v = {value}")["v"]
            yield number, section, key, value, comment or ""


def _code_default(section, key):
    if section is None:  # a top-level key such as help_orders
        default = {f.name: f.default for f in dataclasses.fields(Scenario)}[key]
        return list(default) if isinstance(default, tuple) else default
    return {f.name: f.default for f in dataclasses.fields(SECTIONS[section])}[key]


@pytest.mark.parametrize("name", available_scenarios())
def test_every_value_a_shipped_file_calls_default_is_the_code_default(name):
    """A comment that says "default" means config.py's default for that field; a value the
    scenario chooses itself says "this scenario" (or names its paper source) instead."""
    checked, wrong = 0, []
    for number, section, key, value, comment in _shipped_lines(name):
        if section not in (None, *SECTIONS) or "default" not in comment.lower():
            continue
        checked += 1
        if value != _code_default(section, key):
            wrong.append(f"{name}.toml:{number}: {section}.{key} = {value!r} is labelled "
                         f"default, the code's default is {_code_default(section, key)!r}")
    assert checked >= 10 and not wrong, "\n".join(wrong)


@pytest.mark.parametrize("name", available_scenarios())
def test_every_number_in_a_shipped_file_names_its_source_or_says_default(name):
    bare = [f"{name}.toml:{number}: {section}.{key}"
            for number, section, key, _value, comment in _shipped_lines(name)
            if section in SECTIONS and section != "scenario" and not comment]
    assert not bare


def test_a_file_without_a_table_gets_paper_sims_values_for_it(tmp_path):
    """The code's defaults are paper_sim's: omitting [potential], [human], ... changes nothing."""
    p = tmp_path / "minimal.toml"
    p.write_text('[scenario]\nname = "minimal"\n'
                 '[orders]\nMT = ["motion", "obstacle"]\nOT = ["obstacle", "motion"]\n'
                 'WT = ["obstacle", "hold"]\n'
                 '[[robots]]\nstart = [0.0, 0.0]\ntarget = [1.0, 1.0]\n'
                 'motion_offset = [0.0, 0.0]\nmotion_velocity = [0.1, 0.1]\n')
    minimal, sim = load_scenario(p), load_scenario("paper_sim")
    assert minimal.potential.influence_radius == 2.2 and minimal.safety.activation_radius == 2.2
    assert (minimal.human.ddm_drift_gain, minimal.human.ddm_baseline,
            minimal.human.ddm_noise) == (1.5, 2.5, 0.7)
    assert minimal.fsa.stall_distance == 0.03
    for section in SECTIONS:
        if section != "scenario":
            assert getattr(minimal, section) == getattr(sim, section), section
    assert minimal.dt == sim.dt and minimal.num_steps == sim.num_steps
    assert (minimal.mode_names, minimal.help_orders, minimal.operator_stacks) == (
        sim.mode_names, sim.help_orders, sim.operator_stacks)
