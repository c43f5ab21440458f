"""Policies trained by other trainers, loaded from the files each trainer writes in the test,
as supervisors of ``hmrcs eval``, ``evaluate()`` and sweeps: BenchMARL (MAPPO, QMIX), a TorchRL
policy module, Stable-Baselines3 (PPO, DQN through SuperSuit) and RLlib (PPO, one module per
robot). Each adapter's orders equal the trainer's own deterministic action on the same
observations, and loading writes nothing into what the trainer saved."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.cli import run

from hmrcs_marl.agents.registry import make_supervisor
from hmrcs_marl.config import load_scenario
from hmrcs_marl.envs import hmrcs_v0
from hmrcs_marl.eval.runner import evaluate

pytestmark = pytest.mark.slow

SCENARIO = load_scenario("paper_sim")


def _tree(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` → its bytes' digest (to see that nothing was written)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _observations(n_steps: int = 40, seed: int = 3) -> np.ndarray:
    """``[n, R, D]``: hmrcs_v0's observations along an FSA episode (varied states)."""
    from hmrcs_marl.agents.fsa import FSASupervisor

    env = hmrcs_v0.parallel_env()
    sup = FSASupervisor(SCENARIO)
    sup.reset()
    obs, infos = env.reset(seed=seed)
    rows = []
    for _ in range(n_steps):
        rows.append(np.stack([obs[a] for a in env.possible_agents]))
        obs, _, _, _, infos = env.step(sup.act(obs, infos))
    return np.stack(rows).astype(np.float32)


def _eval_json(*argv) -> dict:
    code, out, err = run("eval", *argv, "--json")
    assert code == 0, err
    return json.loads(out)


# --------------------------------------------------------------------------- BenchMARL

SMALL = dict(task_config={"max_cycles": 40}, max_n_iters=1, checkpoint_at_end=True,
             evaluation=False,
             on_policy_collected_frames_per_batch=80, on_policy_n_envs_per_worker=2,
             on_policy_n_minibatch_iters=1, on_policy_minibatch_size=40,
             off_policy_collected_frames_per_batch=80, off_policy_n_envs_per_worker=2,
             off_policy_n_optimizer_steps=2, off_policy_train_batch_size=32)


@pytest.fixture(scope="module")
def benchmarl_runs(tmp_path_factory):
    """One short MAPPO and one QMIX iteration, checkpointed by BenchMARL."""
    from hmrcs_marl.agents.benchmarl import make_experiment

    root = tmp_path_factory.mktemp("benchmarl")
    runs = {}
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for algo in ("mappo", "qmix"):
            experiment = make_experiment(algo, save_folder=root, **SMALL)
            experiment.run()
            runs[algo] = experiment
    finally:
        torch.set_num_threads(before)
    return runs


def _own_orders(policy, obs: np.ndarray) -> np.ndarray:
    """The TorchRL policy's own deterministic actions for ``obs [n, R, D]``."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    td = TensorDict({"robot": TensorDict({"observation": torch.from_numpy(obs)},
                                         batch_size=obs.shape[:2])}, batch_size=obs.shape[:1])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a = policy(td)["robot", "action"]
    return (a.argmax(-1) if a.shape[-1:] == (3,) and a.ndim == 3 else a).numpy()


@pytest.mark.parametrize("algo", ["mappo", "qmix"])
def test_a_benchmarl_experiment_is_a_supervisor_of_hmrcs_eval(benchmarl_runs, algo):
    experiment = benchmarl_runs[algo]
    folder = Path(experiment.folder_name)
    before = _tree(folder)
    result = _eval_json("--supervisor", f"benchmarl:{folder}", "--seeds", "0")
    assert _tree(folder) == before  # the trainer's files are inputs: nothing written
    assert result["supervisor"] == f"benchmarl:{folder}"
    assert result["episodes"][0]["total"]["switches"] >= 0
    obs = _observations()
    sup = make_supervisor(f"benchmarl:{folder / 'checkpoints' / 'checkpoint_80.pt'}", SCENARIO)
    assert np.array_equal(sup.act_worlds(obs, {}), _own_orders(experiment.policy, obs))


def test_a_saved_torchrl_policy_module_is_a_supervisor(benchmarl_runs, tmp_path):
    policy = benchmarl_runs["mappo"].policy
    file = tmp_path / "policy.pt"
    torch.save(policy, file)
    sup = make_supervisor(f"torchrl:{file}", SCENARIO)
    obs = _observations()
    assert np.array_equal(sup.act_worlds(obs, {}), _own_orders(policy, obs))
    a = evaluate("paper_sim", f"torchrl:{file}", seeds=[0], max_cycles=200)
    b = evaluate("paper_sim", f"benchmarl:{benchmarl_runs['mappo'].folder_name}", seeds=[0],
                 max_cycles=200)
    assert a["episodes"] == b["episodes"]  # one policy, two files: the same episode


def test_a_torchrl_policy_for_another_layout_is_refused_by_name(tmp_path):
    from tensordict.nn import TensorDictModule

    file = tmp_path / "wide.pt"
    torch.save(TensorDictModule(torch.nn.Linear(99, 3), in_keys=[("robot", "observation")],
                                out_keys=[("robot", "action")]), file)
    with pytest.raises(ValueError, match="does not fit the scenario's 3 robots × 21"):
        make_supervisor(f"torchrl:{file}", SCENARIO)


# --------------------------------------------------------------------------- SB3


@pytest.fixture(scope="module")
def sb3_models(tmp_path_factory):
    """PPO and DQN trained a few hundred steps through SuperSuit (parameter sharing)."""
    import supersuit as ss
    from stable_baselines3 import DQN, PPO

    root = tmp_path_factory.mktemp("sb3")
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(
        hmrcs_v0.parallel_env(max_cycles=50)), 1, num_cpus=0, base_class="stable_baselines3")
    files = {}
    ppo = PPO("MlpPolicy", vec, n_steps=32, batch_size=32, n_epochs=1, device="cpu")
    ppo.learn(96)
    dqn = DQN("MlpPolicy", vec, learning_starts=10, buffer_size=500, device="cpu")
    dqn.learn(60)
    for name, model in (("ppo", ppo), ("dqn", dqn)):
        files[name] = root / f"{name}.zip"
        model.save(files[name])
    return files


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_a_stable_baselines3_model_is_a_supervisor(sb3_models, algo):
    from stable_baselines3 import DQN, PPO

    file = sb3_models[algo]
    digest = hashlib.sha256(file.read_bytes()).hexdigest()
    sup = make_supervisor(f"sb3:{file}", SCENARIO)
    model = (PPO if algo == "ppo" else DQN).load(file, device="cpu")
    obs = _observations()
    own, _ = model.predict(obs.reshape(-1, obs.shape[-1]), deterministic=True)
    assert np.array_equal(sup.act_worlds(obs, {}), own.reshape(obs.shape[:2]))
    result = _eval_json("--supervisor", f"sb3:{file}", "--seeds", "0")
    assert result["supervisor"] == f"sb3:{file}"
    assert hashlib.sha256(file.read_bytes()).hexdigest() == digest


def test_a_sweep_runs_a_trainer_s_supervisor_named_relative_to_its_file(sb3_models, tmp_path):
    """sweep.supervisor = "sb3:ppo.zip" beside the sweep file: a cell like hmrcs eval's."""
    file = sb3_models["ppo"]
    (tmp_path / "ppo.zip").write_bytes(file.read_bytes())
    spec = tmp_path / "spec.toml"
    spec.write_text('[sweep]\nname = "trainers"\nseeds = "0"\nsupervisor = ["fsa", '
                    '"sb3:ppo.zip"]\n')
    out = tmp_path / "out"
    code, _, err = run("sweep", "run", spec, "--out", out, "--backend", "serial", "--quiet")
    assert code == 0, err
    db = sqlite3.connect(out / "results.sqlite")
    (switches,) = db.execute("SELECT switches FROM results WHERE robot = 'total' AND "
                             "supervisor LIKE 'sb3:%'").fetchone()
    direct = evaluate("paper_sim", f"sb3:{tmp_path / 'ppo.zip'}", seeds=[0])
    assert switches == direct["episodes"][0]["total"]["switches"]


def test_a_stable_baselines3_model_for_another_layout_is_refused(sb3_models):
    fleet = load_scenario("fleet_100")
    with pytest.raises(ValueError, match="the model was made for observations"):
        make_supervisor(f"sb3:{sb3_models['ppo']}", fleet)


# --------------------------------------------------------------------------- RLlib


@pytest.fixture(scope="module")
def rllib_checkpoint(tmp_path_factory):
    """docs/trainers.md's recipe: PPO, one module per robot, one iteration, saved."""
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    register_env("hmrcs_v0", lambda cfg: ParallelPettingZooEnv(
        hmrcs_v0.parallel_env(max_cycles=50)))
    robots = hmrcs_v0.parallel_env().possible_agents
    folder = tmp_path_factory.mktemp("rllib") / "checkpoint"
    ray.init(num_cpus=1, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    try:
        algo = (PPOConfig().environment("hmrcs_v0").env_runners(num_env_runners=0)
                .training(train_batch_size_per_learner=200, minibatch_size=50, num_epochs=1)
                .multi_agent(policies=set(robots),
                             policy_mapping_fn=lambda agent_id, *args, **kwargs: agent_id)
                .rl_module(rl_module_spec=MultiRLModuleSpec(
                    rl_module_specs={r: RLModuleSpec() for r in robots}))
                .debugging(seed=0)).build_algo()
        algo.train()
        algo.save(str(folder))
        algo.stop()
    finally:
        ray.shutdown()
    return folder


def test_an_rllib_checkpoint_is_a_supervisor(rllib_checkpoint):
    from ray.rllib.core.rl_module.rl_module import RLModule

    before = _tree(rllib_checkpoint)
    sup = make_supervisor(f"rllib:{rllib_checkpoint}", SCENARIO)
    multi = RLModule.from_checkpoint(str(rllib_checkpoint / "learner_group" / "learner" /
                                         "rl_module"))
    obs = _observations()
    with torch.no_grad():
        own = np.stack([multi[f"robot_{i}"].forward_inference(
            {"obs": torch.from_numpy(obs[:, i])})["action_dist_inputs"].argmax(-1).numpy()
            for i in range(3)], axis=1)
    assert np.array_equal(sup.act_worlds(obs, {}), own)
    result = evaluate("paper_sim", f"rllib:{rllib_checkpoint}", seeds=[0], max_cycles=200)
    assert result["supervisor"] == f"rllib:{rllib_checkpoint}"
    assert _tree(rllib_checkpoint) == before


def test_hmrcs_operate_takes_a_trainer_s_supervisor_and_protects_its_file(sb3_models):
    """The console session resolves --supervisor through the same registry; the model file
    is an input its --record may not replace."""
    import asyncio

    pytest.importorskip("aiohttp")
    from hmrcs_marl.agents.adapters.sb3 import SB3Supervisor
    from hmrcs_marl.eval.operate import OperateConfig, OperateSession
    from hmrcs_marl.fileio import OutputError

    file = sb3_models["ppo"]
    cfg = dict(scenario="paper_sim", supervisor=f"sb3:{file}", port=0, no_browser=True,
               max_cycles=20)
    session = OperateSession(OperateConfig(**cfg))
    try:
        assert isinstance(session.supervisor, SB3Supervisor)
    finally:
        asyncio.run(session.close())
    with pytest.raises(OutputError, match="input"):
        OperateSession(OperateConfig(**cfg, record=str(file), force=True))
