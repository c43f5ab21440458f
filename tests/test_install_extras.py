"""The core install (no ``[rl]`` extra) steps the env with the FSA; a learning command says in
one line which ``pip install`` it needs. Run in a fresh interpreter in which torch, rsl_rl and
tensorboard cannot be imported, as on a machine that never installed them."""

import subprocess
import sys
import textwrap

import pytest

#: Prepended to every snippet: an import hook that makes the ``[rl]`` modules missing.
WITHOUT_RL = textwrap.dedent("""
    import sys

    class _WithoutRL:
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in ("torch", "rsl_rl", "tensorboard"):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, _WithoutRL())
""")

RL_LINE = "pip install 'hmrcs-marl[rl]'"


def without_rl(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT_RL + textwrap.dedent(code), *args],
                          capture_output=True, text=True, timeout=600)


def test_the_blocker_blocks():
    res = without_rl("import torch")
    assert res.returncode != 0 and "No module named 'torch'" in res.stderr


def test_core_package_steps_an_episode_with_the_fsa_without_torch():
    res = without_rl("""
        import hmrcs_marl, hmrcs_marl.envs, hmrcs_marl.agents, hmrcs_marl.human_models
        import hmrcs_marl.eval, hmrcs_marl.cli.main
        from hmrcs_marl.agents import FSASupervisor
        from hmrcs_marl.envs import hmrcs_v0
        env = hmrcs_v0.parallel_env(scenario="paper_sim", human="scripted")
        sup = FSASupervisor(env.scenario)
        sup.reset()
        obs, infos = env.reset(seed=0)
        steps = 0
        while env.agents:
            obs, rewards, terms, truncs, infos = env.step(sup.act(obs, infos))
            steps += 1
        assert steps == env.scenario.num_steps, steps
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "rsl_rl"))
        assert not loaded, loaded
        print("stepped", steps)
    """)
    assert res.returncode == 0, res.stderr
    assert "stepped 2000" in res.stdout


CLI = """
    from hmrcs_marl.cli.main import main
    raise SystemExit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("argv, what", [
    (["eval", "--supervisor", "rlts", "--seeds", "0"], "the RLTS supervisor"),
    (["eval", "--kb", "KB", "--seeds", "0"], "the knowledge base"),
    (["train", "--out", "RUN"], "hmrcs train"),
    (["train", "--help"], "hmrcs train"),
    (["bench", "dqn", "--quick"], "hmrcs bench dqn"),
])
def test_a_learning_command_without_torch_is_one_line_naming_the_extra(tmp_path, argv, what):
    argv = [a.replace("KB", str(tmp_path / "kb.sqlite")).replace("RUN", str(tmp_path / "run"))
            for a in argv]
    res = without_rl(CLI, *argv)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"hmrcs {argv[0]}: error: {what} needs PyTorch")
    assert lines[0].endswith(RL_LINE)
    assert not (tmp_path / "kb.sqlite").exists() and not (tmp_path / "run").exists()


def test_the_fsa_commands_run_without_torch():
    res = without_rl(CLI, "eval", "--seeds", "0", "--json")
    assert res.returncode == 0, res.stderr
    assert '"supervisor": "fsa"' in res.stdout
    res = without_rl(CLI, "scenarios")
    assert res.returncode == 0 and "paper_sim" in res.stdout


def test_a_torch_backed_name_without_torch_says_which_extra():
    res = without_rl("""
        try:
            from hmrcs_marl.agents import DQNAgents
        except ImportError as err:
            print(err)
        else:
            raise SystemExit("imported without torch")
    """)
    assert res.returncode == 0, res.stderr
    assert RL_LINE in res.stdout


def test_the_agents_package_exports_its_public_names():
    import hmrcs_marl.agents as agents

    assert "knowledge base" in agents.__doc__ and "supervisor" in agents.__doc__
    for name in ("DQNAgents", "DQNConfig", "FSASupervisor", "KnowledgeBaseAgent",
                 "KnowledgeBaseConfig", "KnowledgeBaseStore", "TrainConfig", "Supervisor"):
        assert name in agents.__all__, name
    for name in agents.__all__:
        assert getattr(agents, name) is not None, name
    from hmrcs_marl.agents import DQNAgents, KnowledgeBaseAgent
    from hmrcs_marl.agents.dqn import DQNAgents as direct
    from hmrcs_marl.agents.knowledge_base.agent import KnowledgeBaseAgent as direct_kb

    assert DQNAgents is direct and KnowledgeBaseAgent is direct_kb
