"""hmrcs train: a tiny run writes its checkpoint and loss curve, resumes, and evaluates."""

import csv

import pytest

from hmrcs_marl.agents.dqn import DQNAgents, DQNConfig
from hmrcs_marl.agents.train import TrainConfig, train
from hmrcs_marl.cli.main import main
from hmrcs_marl.eval.figures.loss import write_run_td_loss


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = TrainConfig(num_worlds=2, total_steps=60, max_cycles=40, checkpoint_every=30,
                      eval_every=60, eval_seeds=(0,),
                      dqn=DQNConfig(hidden_dims=(16, 16), learning_starts=8, batch_size=8))
    (out / "td_loss.png").write_bytes(b"an earlier run's figure")
    agents = train(cfg, out, progress=False)
    # training writes the loss data only (agents/ draws no figure) and drops the stale figure
    assert (out / "td_loss.csv").is_file() and not (out / "td_loss.png").exists()
    assert write_run_td_loss(out) == out / "td_loss.png"  # what hmrcs train does next
    return out, cfg, agents


def test_tiny_training_run_writes_its_outputs(tiny_run):
    out, cfg, agents = tiny_run
    # 2 worlds add 2 transitions a step: learning starts once 8 are stored (after step 4)
    assert agents.stats.env_steps == 60 and agents.stats.grad_steps == 60 - 8 // 2 + 1
    rows = list(csv.reader(open(out / "td_loss.csv")))
    assert rows[0] == ["grad_step", "td_loss"] and len(rows) == 1 + agents.stats.grad_steps
    assert (out / "td_loss.png").stat().st_size > 1000
    assert any((out / "tb").iterdir())
    again = DQNAgents.load(out / "checkpoint.pt")
    assert again.stats.env_steps == 60
    assert DQNAgents.load(out / "best.pt").stats.env_steps == 60  # the greedy eval's best


def test_resume_continues_from_the_checkpoint(tiny_run):
    out, cfg, _ = tiny_run
    more = TrainConfig(**{**cfg.__dict__, "total_steps": 80})
    agents = train(more, out, resume=True, progress=False)
    assert agents.stats.env_steps == 80
    assert not (out / "td_loss.png").exists()  # (drawn from the old td_loss.csv: stale)
    write_run_td_loss(out)  # what hmrcs train does next


def test_eval_with_the_rlts_checkpoint(tiny_run, capsys):
    out, _, _ = tiny_run
    assert main(["eval", "--supervisor", f"rlts:{out / 'checkpoint.pt'}", "--seeds", "0",
                 "--json"]) == 0
    assert '"supervisor": "rlts:' in capsys.readouterr().out


def test_eval_with_a_bad_checkpoint_is_one_clear_line(tmp_path, capsys):
    bad = tmp_path / "x.pt"
    bad.write_text("nope")
    assert main(["eval", "--supervisor", f"rlts:{bad}", "--seeds", "0"]) == 2
    assert "x.pt: not a readable checkpoint" in capsys.readouterr().err


def test_train_config_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown key.*num_world"):
        TrainConfig.from_dict({"num_world": 3})


def test_ctrl_c_saves_a_checkpoint_and_returns(tmp_path, monkeypatch):
    cfg = TrainConfig(num_worlds=2, total_steps=1000, max_cycles=40, eval_every=0,
                      dqn=DQNConfig(hidden_dims=(16, 16), learning_starts=8, batch_size=8))
    real = DQNAgents.learn
    calls = {"n": 0}

    def interrupted(self):
        calls["n"] += 1
        if calls["n"] == 25:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(DQNAgents, "learn", interrupted)
    agents = train(cfg, tmp_path, progress=False)
    assert agents.stats.env_steps == 25  # stopped where it was interrupted
    assert DQNAgents.load(tmp_path / "checkpoint.pt").stats.env_steps == 25
    assert (tmp_path / "td_loss.csv").exists()


def _training_and_evaluation_envs(tmp_path, monkeypatch, **train_fields):
    """Train briefly (``train_fields`` override the small defaults); return the vector envs
    ``train`` made: the training env, then the greedy evaluation's (if any)."""
    import hmrcs_marl.agents.train as train_mod

    made = []

    class Recording(train_mod.HMRCSVectorEnv):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(train_mod, "HMRCSVectorEnv", Recording)
    fields = {"num_worlds": 2, "total_steps": 10, "max_cycles": 10, "eval_every": 10,
              "eval_seeds": (0,), **train_fields}
    cfg = TrainConfig(**fields,
                      dqn=DQNConfig(hidden_dims=(16, 16), learning_starts=8, batch_size=8))
    train(cfg, tmp_path, progress=False)
    return made


def _cli_train_configs(tmp_path, monkeypatch, *extra_args):
    """The TrainConfig `hmrcs train` builds with each of ``extra_args`` (lists of flags)."""
    import hmrcs_marl.agents.train as train_mod

    seen = []
    monkeypatch.setattr(train_mod, "train", lambda cfg, out, **kw: seen.append(cfg))
    for args in extra_args:
        assert main(["train", "--out", str(tmp_path), *args, "--quiet"]) == 0
    return seen


def test_safety_penalty_reaches_the_training_reward_only(tmp_path, monkeypatch):
    trained, evaluated = _training_and_evaluation_envs(tmp_path, monkeypatch,
                                                       safety_penalty=60.0)
    assert trained.scenario.reward.safety_penalty == 60.0
    assert trained.engine.scenario.reward.safety_penalty == 60.0
    assert evaluated.scenario.reward.safety_penalty == 12.0  # eq 26, the unmodified scenario
    # by default the scenario's penalty is kept
    assert TrainConfig().safety_penalty is None


def test_cli_safety_penalty_flag(tmp_path, monkeypatch):
    seen = _cli_train_configs(tmp_path, monkeypatch, ["--safety-penalty", "40"], [])
    assert [c.safety_penalty for c in seen] == [40.0, None]


def test_collision_penalty_reaches_the_training_reward_only(tmp_path, monkeypatch):
    trained, evaluated = _training_and_evaluation_envs(tmp_path, monkeypatch,
                                                       collision_penalty=700.0)
    assert trained.engine.scenario.reward.collision_penalty == 700.0
    assert evaluated.engine.scenario.reward.collision_penalty == 0.0  # the unmodified scenario
    assert TrainConfig().collision_penalty == 0.0


def test_cli_collision_penalty_flag(tmp_path, monkeypatch):
    seen = _cli_train_configs(tmp_path, monkeypatch, ["--collision-penalty", "900"], [])
    assert [c.collision_penalty for c in seen] == [900.0, 0.0]


def test_cli_epsilon_decay_flag(tmp_path, monkeypatch):
    seen = _cli_train_configs(tmp_path, monkeypatch, ["--epsilon-decay", "0.999"], [])
    assert [c.dqn.epsilon_decay for c in seen] == [0.999, DQNConfig().epsilon_decay]


def _depth(eng):
    import numpy as np

    return np.maximum(0.0, eng.scenario.safety.d_safe - eng.world.min_obstacle_distance)


@pytest.mark.parametrize("key, charge", [
    # metres inside d_safe, on the steps the supervisor's order (not the operator) drove
    ("safety_depth_penalty", lambda eng: _depth(eng) * ~eng.under_control),
    # metres of tracking error, on the same steps
    ("tracking_penalty", lambda eng: eng.world.true_tracking_error * ~eng.under_control),
    # steps whose order requested help (WT)
    ("help_penalty", lambda eng: eng.help_requested.astype(float)),
])
def test_training_reward_extensions_charge_what_they_say(key, charge):
    """reward.<key> = k · charge per step (0 by default: eq 24-26); the orders drive robot_1
    into the o3/o7 gap (MT) and request help on the way (WT every 10th step)."""
    import numpy as np

    from hmrcs_marl.envs.vector import HMRCSVectorEnv

    paper = HMRCSVectorEnv(1, scenario="paper_sim", human="scripted", max_cycles=500)
    extended = HMRCSVectorEnv(1, scenario="paper_sim", human="scripted", max_cycles=500,
                              **{f"reward__{key}": 100.0})
    assert getattr(paper.scenario.reward, key) == 0.0
    paper.reset(seed=0)
    extended.reset(seed=0)
    wt = paper.scenario.order_names.index("WT")
    charged = 0
    for t in range(400):
        orders = np.full((1, 3), wt if t % 10 == 9 else 0, dtype=np.int64)
        _, r0, *_ = paper.step(orders)
        _, r1, *_ = extended.step(orders)
        eng = extended.engine
        want = 100.0 * charge(eng) * eng.world.alive
        np.testing.assert_allclose(r0 - r1, want, atol=1e-2)
        charged += int((want > 0).sum())
    assert charged > 0


def test_stagger_starts_spreads_the_worlds_over_the_episode(tmp_path, monkeypatch):
    """World w's first episode is cut after (w+1)/B of max_cycles; later ones are full."""
    [trained] = _training_and_evaluation_envs(tmp_path, monkeypatch, num_worlds=4,
                                              max_cycles=8, eval_every=0, stagger_starts=True)
    # first episodes end at steps 2, 4, 6, 8; then 8-step episodes: world 0 again at step 10
    assert trained.engine.world.step_count.tolist() == [0, 6, 4, 2]
    assert list(trained.engine.max_cycles) == [8, 8, 8, 8]
    assert TrainConfig().stagger_starts is False


def test_fsa_guidance_explores_with_the_fsa_orders(tmp_path, monkeypatch):
    """With guidance 1 and ε = 1 every stored action is the FSA's; off by default."""
    import numpy as np

    import hmrcs_marl.agents.train as train_mod

    monkeypatch.setattr(train_mod.FSASupervisor, "act_batch",
                        lambda self, pos, near, err: np.full(near.shape, 2))
    cfg = TrainConfig(num_worlds=2, total_steps=12, max_cycles=6, eval_every=0,
                      fsa_guidance=1.0,
                      dqn=DQNConfig(hidden_dims=(16, 16), learning_starts=8, batch_size=8,
                                    epsilon_start=1.0, epsilon_decay=1.0, epsilon_min=1.0))
    agents = train(cfg, tmp_path, progress=False)
    stored = agents.replay.action[:, :agents.replay.size]
    assert stored.shape[1] == 24 and (stored == 2).all()
    assert TrainConfig().fsa_guidance == 0.0


def test_cli_training_option_flags(tmp_path, monkeypatch):
    seen = _cli_train_configs(
        tmp_path, monkeypatch,
        ["--safety-depth-penalty", "150", "--help-penalty", "6", "--tracking-penalty", "2",
         "--stagger-starts", "--fsa-guidance", "0.7", "--buffer-capacity", "20000",
         "--batch-size", "128"], [])

    def picked(c):
        return (c.safety_depth_penalty, c.help_penalty, c.tracking_penalty, c.stagger_starts,
                c.fsa_guidance, c.dqn.buffer_capacity, c.dqn.batch_size)

    default = DQNConfig()
    assert picked(seen[0]) == (150.0, 6.0, 2.0, True, 0.7, 20000, 128)
    assert picked(seen[1]) == (0.0, 0.0, 0.0, False, 0.0, default.buffer_capacity,
                               default.batch_size)


def test_every_training_reward_field_reaches_the_training_env(tmp_path, monkeypatch):
    """The TrainConfig fields named like a scenario [reward] field are the training reward,
    passed in one place (reward_overrides): a new penalty cannot be forgotten on the way."""
    import dataclasses

    from hmrcs_marl.config import Reward

    names = sorted({f.name for f in dataclasses.fields(TrainConfig)}
                   & {f.name for f in dataclasses.fields(Reward)})
    assert len(names) == 7  # the six extensions and eq 26's safety penalty
    values = {name: 10.0 + i for i, name in enumerate(names)}
    [trained] = _training_and_evaluation_envs(tmp_path, monkeypatch, eval_every=0, **values)
    assert {n: getattr(trained.scenario.reward, n) for n in names} == values


def test_resume_without_a_checkpoint_is_refused(tmp_path):
    from hmrcs_marl.fileio import OutputError

    with pytest.raises(OutputError, match="no checkpoint.pt to resume from"):
        train(TrainConfig(num_worlds=1, total_steps=1), tmp_path / "run", resume=True,
              progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("flags, field", [
    (["--hidden-dims", "0"], "hidden_dims"),          # was an IndexError inside rsl_rl
    (["--total-steps", "-5"], "total_steps"),         # was accepted: a checkpoint of nothing
    (["--epsilon-start", "2"], "epsilon_start"),      # was accepted
    (["--learning-rate", "-1"], "learning_rate"),     # was torch's "Invalid learning rate"
    (["--num-worlds", "0"], "num_worlds"),
    (["--fsa-guidance", "1.5"], "fsa_guidance"),
    (["--switch-penalty", "-1"], "switch_penalty"),
    (["--human", "bogus"], "human"),                  # left a run folder behind
])
def test_bad_training_options_are_one_line_and_make_no_run_folder(tmp_path, capsys, flags,
                                                                 field):
    out = tmp_path / "run"
    assert main(["train", "--out", str(out), "--quiet", *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and field in err, err
    assert not out.exists()


def test_the_run_s_fig_12_is_the_one_fig_12_titled_with_the_run(tiny_run):
    """Fig. 12 is drawn in one place: the run's td_loss.png is, byte for byte, the figure that
    ``hmrcs plot --td-loss`` and the report draw from its td_loss.csv, and its title names
    the run's scenario, supervisor, human and seed (read from train_config.json beside it),
    not the CSV's path."""
    from hmrcs_marl.eval.figures.loss import read_td_loss, td_loss_figure, td_loss_title
    from hmrcs_marl.style import figure_bytes

    out, cfg, _ = tiny_run
    csv_path = out / "td_loss.csv"
    title = td_loss_title(csv_path)
    assert title == f"{cfg.scenario}, RLTS + {cfg.human}, seed {cfg.seed}"
    fig = td_loss_figure(read_td_loss(csv_path), title)
    assert fig.axes[0].get_title().splitlines() == [title, "RLTS training loss (paper Fig. 12)"]
    assert (out / "td_loss.png").read_bytes() == figure_bytes(fig)
    from hmrcs_marl.cli.plot import parse_figures, plot_traces  # hmrcs plot --td-loss

    drawn = plot_traces([], out / "plot", parse_figures("12", kb=False, td=True),
                        td_loss=csv_path)
    assert [p.name for p in drawn] == ["fig12_td_loss.png"]
    assert drawn[0].read_bytes() == figure_bytes(fig)
