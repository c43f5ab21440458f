"""BenchMARL on hmrcs_v0 (hmrcs_marl.envs.benchmarl): the task's specs and seeding, its checks
by name, and one short iteration each of MAPPO (on-policy, centralised critic on the state) and
QMIX (off-policy, mixer on the state) on paper_sim, on CPU."""

import subprocess
import sys
import textwrap

import pytest
import torch
from benchmarl.algorithms import QmixConfig
from benchmarl.experiment import Callback, Experiment
from torchrl.envs.utils import check_env_specs

from hmrcs_marl.agents.benchmarl import (
    ALGORITHMS,
    EXPERIMENT_DEFAULTS,
    experiment_config,
    make_experiment,
    model_config,
)
from hmrcs_marl.agents.dqn import DQNConfig
from hmrcs_marl.agents.dqn_fast import intra_op_threads
from hmrcs_marl.config import available_scenarios
from hmrcs_marl.envs.benchmarl import GROUP, HMRCSTask
from hmrcs_marl.envs.torchrl import HMRCSTorchRLEnv

pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested",
                                        "ignore::DeprecationWarning",
                                        "ignore:No episode terminated")

ROBOTS = ["robot_0", "robot_1", "robot_2"]


def _env(seed: int, num_envs: int = 2, max_cycles: int = 20, task=HMRCSTask.PAPER_SIM):
    task = task.get_task({"max_cycles": max_cycles})
    return task, task.get_env_fun(num_envs=num_envs, continuous_actions=False, seed=seed,
                                  device="cpu")()


def _always_ot(td):
    """A fixed order (OT for every robot), so only the env's own noise varies."""
    return td.set((GROUP, "action"), torch.ones(td.batch_size + (3,), dtype=torch.int64))


def _rollout(env, steps: int):
    return env.rollout(steps, policy=_always_ot, break_when_any_done=False)


def test_one_task_per_shipped_scenario_with_the_task_config_defaults():
    assert [t.name.lower() for t in HMRCSTask] == available_scenarios()
    task = HMRCSTask.PAPER_SIM.get_task()
    assert task.config == {"human": None, "max_cycles": None}
    assert task.env_name() == "hmrcs"
    assert task.supports_discrete_actions() and not task.supports_continuous_actions()
    assert {"ippo", "mappo", "iql", "qmix"} <= set(ALGORITHMS)
    assert "maddpg" not in ALGORITHMS  # continuous actions only


def test_task_specs_are_the_robots_observation_state_and_infos():
    task, env = _env(seed=0)
    check_env_specs(env)
    assert isinstance(env, HMRCSTorchRLEnv) and env.batch_size == (2,)  # one batched env
    assert task.group_map(env) == {GROUP: ROBOTS}
    assert task.max_steps(env) == 20
    assert HMRCSTask.PAPER_SIM.get_task().max_steps(env) == 2000  # the paper's 100 s at 20 Hz
    obs = task.observation_spec(env)
    assert list(obs.keys(True, True)) == [(GROUP, "observation")]  # no mask, info or state
    assert obs[GROUP, "observation"].shape == (3, 21)
    assert task.state_spec(env)["state"].shape == (70,)
    info = task.info_spec(env)
    assert (GROUP, "info", "intervention") in info.keys(True, True)
    assert task.action_spec(env)[GROUP, "action"].space.n == 3  # MT, OT, WT
    assert task.action_mask_spec(env) is None
    env.close()


def test_copies_are_seeded_apart_every_episode_and_the_same_seed_repeats():
    # paper_experiment: UWB noise and disturbances (paper_sim is an ideal simulation: with the
    # scripted human its episodes do not depend on the seed)
    task = HMRCSTask.PAPER_EXPERIMENT
    _, env = _env(seed=7, task=task)
    data = _rollout(env, 30)  # over the truncation at step 20 and the reset after it
    _, again = _env(seed=7, task=task)
    _, other = _env(seed=8, task=task)
    obs = data["next", GROUP, "observation"]
    assert torch.equal(obs, _rollout(again, 30)["next", GROUP, "observation"])  # bit for bit
    assert not torch.equal(obs, _rollout(other, 30)["next", GROUP, "observation"])
    assert not torch.equal(obs[0], obs[1])  # copy 0 and copy 1 draw different noise
    done = data["next", "done"].squeeze(-1)
    assert done[:, 19].all() and done.sum() == 2  # each copy truncated once, at step 20
    # the episode after the reset is drawn anew (TorchRL seeds only the first reset)
    assert not torch.equal(data["next", GROUP, "observation"][:, 20],
                           data["next", GROUP, "observation"][:, 0])
    for e in (env, again, other):
        e.close()


@pytest.mark.parametrize("config, message", [
    ({"humans": "ddm"}, "BenchMARL task hmrcs/paper_sim: unknown key(s) humans (expected: "
                        "human, max_cycles)"),
    ({"max_cycles": 0}, "BenchMARL task hmrcs/paper_sim: max_cycles: expected a positive "
                        "integer, got 0"),
    ({"human": 3}, "human: expected a human model name or null, got 3"),
    ({"human": "dmm"}, "BenchMARL task hmrcs/paper_sim: human: unknown model 'dmm'"),
])
def test_a_bad_task_config_is_named(config, message):
    with pytest.raises(ValueError) as err:
        HMRCSTask.PAPER_SIM.get_task(config)
    assert message in str(err.value)


def test_task_config_from_yaml_and_its_errors_name_the_file(tmp_path):
    good = tmp_path / "paper_sim.yaml"
    good.write_text("human: ddm\nmax_cycles: 400\n", encoding="utf-8")
    assert HMRCSTask.PAPER_SIM.get_from_yaml(good).config == {"human": "ddm", "max_cycles": 400}
    bad = tmp_path / "bad.yaml"
    bad.write_text("max_cycle: 400\n", encoding="utf-8")
    with pytest.raises(ValueError, match=f"{bad}: unknown key"):
        HMRCSTask.PAPER_SIM.get_from_yaml(bad)
    with pytest.raises(ValueError, match="missing.yaml: cannot read"):
        HMRCSTask.PAPER_SIM.get_from_yaml(tmp_path / "missing.yaml")


def test_experiment_defaults_are_table_1s_and_bad_arguments_are_named(tmp_path):
    table_1 = DQNConfig()
    frames = EXPERIMENT_DEFAULTS["exploration_anneal_frames"]
    eps0, decay, floor = table_1.epsilon_start, table_1.epsilon_decay, table_1.epsilon_min
    # ε₀·γ_ε^n reaches the floor first at n = frames: BenchMARL's linear anneal ends there
    assert eps0 * decay ** frames <= floor < eps0 * decay ** (frames - 1)
    config = experiment_config(lr=1e-4)
    assert config.lr == 1e-4 and config.hard_target_update_frequency == 50
    assert config.off_policy_memory_size == 5000 and config.exploration_eps_init == 0.8
    assert not config.soft_target_update and config.loggers == ["csv"]
    config.loggers.append("tensorboard")
    assert EXPERIMENT_DEFAULTS["loggers"] == ["csv"]  # a config's lists are its own
    assert model_config().num_cells == [128, 128]
    with pytest.raises(ValueError, match="unknown field.*max_iters"):
        experiment_config(max_iters=3)
    with pytest.raises(ValueError, match="algorithm: unknown 'maddpg'.*ippo"):
        make_experiment("maddpg", save_folder=tmp_path)
    with pytest.raises(ValueError, match="task: unknown scenario 'paper'"):
        make_experiment("mappo", task="paper", save_folder=tmp_path)
    with pytest.raises(ValueError, match="seed: expected a non-negative integer"):
        make_experiment("mappo", seed=-1, save_folder=tmp_path)
    assert not any(tmp_path.iterdir())  # refused before BenchMARL made a folder


def test_benchmarls_own_objects_build_an_experiment_with_the_ddm_human(tmp_path):
    """docs/trainers.md's second recipe: the task, BenchMARL's QMIX and our configs."""
    task = HMRCSTask.PAPER_SIM.get_task({"human": "ddm", "max_cycles": 40})
    config = experiment_config(save_folder=str(tmp_path), max_n_iters=1,
                               off_policy_n_envs_per_worker=2, evaluation_episodes=2)
    assert config.max_n_frames is None  # max_n_iters alone: BenchMARL's 3M frames dropped
    experiment = Experiment(task=task, algorithm_config=QmixConfig.get_from_yaml(),
                            model_config=model_config(), seed=0, config=config)
    assert experiment.group_map == {GROUP: ROBOTS} and experiment.max_steps == 40
    assert experiment.config.hard_target_update_frequency == 50
    env = experiment.test_env
    check_env_specs(env)  # every step's infos keep the reset's keys
    data = env.rollout(40, break_when_any_done=False)  # random orders, one whole episode
    assert data["next", "done"][:, -1].all()
    # hmrcs_v0 gives the same info keys at reset and at every step, the DDM human's evidence
    # included, so TorchRL's spec holds it (it failed on a key new after the reset)
    assert (GROUP, "info", "ddm_evidence") in env.full_observation_spec.keys(True, True)
    experiment.close()


def test_without_benchmarl_the_import_names_the_extra():
    blocker = textwrap.dedent("""
        import sys

        class _WithoutBenchMARL:
            def find_spec(self, name, path=None, target=None):
                if name.partition(".")[0] == "benchmarl":
                    raise ModuleNotFoundError(f"No module named {name!r}", name=name)
                return None

        sys.meta_path.insert(0, _WithoutBenchMARL())
        try:
            import hmrcs_marl.envs.benchmarl
        except ImportError as err:
            print(type(err).__name__, err)
    """)
    res = subprocess.run([sys.executable, "-c", blocker], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ("MissingExtraError the BenchMARL task "
                                  "(hmrcs_marl.envs.benchmarl) needs BenchMARL: "
                                  "pip install 'hmrcs-marl[benchmarl]'")


class Recorder(Callback):
    """Keeps what BenchMARL collected and the losses it trained with."""

    def __init__(self):
        super().__init__()
        self.batches, self.losses = [], []

    def on_batch_collected(self, batch):
        self.batches.append(batch.clone())

    def on_train_end(self, training_td, group):
        self.losses.append((group, training_td.clone()))


#: Small: 2 copies x 40 steps (one episode each, max_cycles = 40) per iteration.
SMALL = dict(task_config={"max_cycles": 40}, max_n_iters=1, checkpoint_at_end=True,
             evaluation=True, evaluation_episodes=1,
             on_policy_collected_frames_per_batch=80, on_policy_n_envs_per_worker=2,
             on_policy_n_minibatch_iters=1, on_policy_minibatch_size=40,
             off_policy_collected_frames_per_batch=80, off_policy_n_envs_per_worker=2,
             off_policy_n_optimizer_steps=2, off_policy_train_batch_size=32)


def _check_the_iteration(experiment: Experiment, recorder: Recorder, loss_keys: list[str]):
    assert experiment.n_iters_performed == 1 and experiment.total_frames == 80
    (batch,) = recorder.batches
    assert batch.batch_size == (2, 40)  # the two copies, 40 steps each
    assert batch[GROUP, "observation"].shape == (2, 40, 3, 21)
    assert batch["state"].shape == (2, 40, 70) and torch.isfinite(batch["state"]).all()
    assert torch.isfinite(batch["next", GROUP, "reward"]).all()
    status = batch["next", GROUP, "info", "intervention"]
    assert ((status >= 0) & (status <= 3)).all()
    assert batch["next", "done"][:, -1].all()  # the episodes end at max_cycles
    ((group, losses),) = recorder.losses
    assert group == GROUP
    for key in loss_keys:
        assert torch.isfinite(losses[key]).all(), key
    folder = experiment.folder_name
    (checkpoint,) = (folder / "checkpoints").glob("*.pt")
    assert checkpoint.name == "checkpoint_80.pt"
    (csv,) = folder.rglob("collection_operator_driven.csv")
    fraction = float(csv.read_text().strip().splitlines()[-1].split(",")[-1])
    assert 0.0 <= fraction <= 1.0
    assert list(folder.glob("*.json"))  # the marl-eval record
    reloaded = Experiment.reload_from_file(str(checkpoint))  # the task pickles and rebuilds
    assert reloaded.n_iters_performed == 1 and reloaded.group_map == {GROUP: ROBOTS}


@pytest.fixture
def one_thread():
    """One torch thread: tiny networks on 2 shared cores run faster without a second one."""
    with intra_op_threads(1):
        yield


@pytest.mark.slow
def test_mappo_one_short_iteration_on_paper_sim(tmp_path, one_thread):
    recorder = Recorder()
    experiment = make_experiment("mappo", save_folder=tmp_path, callbacks=[recorder], **SMALL)
    experiment.run()
    _check_the_iteration(experiment, recorder, ["loss_objective", "loss_critic"])


@pytest.mark.slow
def test_qmix_one_short_iteration_on_paper_sim(tmp_path, one_thread):
    recorder = Recorder()
    experiment = make_experiment("qmix", save_folder=tmp_path, callbacks=[recorder], **SMALL)
    assert "state" in experiment.losses[GROUP].mixer_network.in_keys  # the mixer's input
    experiment.run()
    _check_the_iteration(experiment, recorder, ["loss"])
    assert len(experiment.replay_buffers[GROUP]) == 80
