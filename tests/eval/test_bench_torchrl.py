"""``hmrcs bench torchrl``: the quick run measures ours, the raw vector env, VMAS and the former
PettingZooWrapper path, and prints both ratios beside their goals."""

import math

import pytest
from helpers.cli import run

from hmrcs_marl.eval.bench.common import GOALS

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_bench_torchrl_quick():
    code, text, err = run("bench", "torchrl", "--quick")
    assert code == 0, err
    for part in ("HMRCSTorchRLEnv, SyncDataCollector", "HMRCSVectorEnv, raw",
                 "VMAS navigation, VmasEnv", "PettingZooWrapper x 8 in a SerialEnv",
                 "ratio TorchRL env / raw vector env", GOALS["torchrl"].text,
                 GOALS["torchrl_vmas"].text):
        assert part in text, part


def test_the_measurement_gives_every_rate_and_ratio():
    from hmrcs_marl.eval.bench.torchrl import bench_torchrl

    res = bench_torchrl(worlds=4, steps=10, rounds=2, chunk=5, pettingzoo=False)
    assert res["steps"] == 10 and res["pettingzoo_steps"] == 0 and "pettingzoo" not in res
    for key in ("ours", "raw", "vmas", "ratio_raw", "ratio_vmas", "ratio_raw_cpu"):
        assert math.isfinite(res[key]) and res[key] > 0, key
    assert res["ratio_raw"] == pytest.approx(res["ours"] / res["raw"])
