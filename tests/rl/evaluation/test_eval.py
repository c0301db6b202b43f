"""costar-eval: trained runs loaded back, evaluated per task, reported side by side."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tiny_runs import TINY_EPOCH, tiny_loop

from costar_data.encoder import EncoderConfig, SafeTaskEncoder, save_checkpoint
from costar_data.rl.evaluation.cli import main as eval_main
from costar_data.rl.evaluation.evaluate import evaluate_task
from costar_data.rl.loop import train
from costar_data.rl.policy import load_policy
from costar_data.rl.run.checkpoint import RunCheckpointError
from costar_data.store import Store
from costar_data.tasks import TaskSpec


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    torch.manual_seed(0)
    encoder = root / "encoder.pt"
    save_checkpoint(encoder, SafeTaskEncoder(EncoderConfig(window=8, width=16, heads=2, layers=1,
                                                           ff_width=32, z_dim=4), 44, 2))
    out = {}
    for algo in ("costar", "mcrpo"):
        cfg = tiny_loop(root, algo, algo=algo, steps=TINY_EPOCH, max_episode_steps=50,
                        encoder=str(encoder) if algo == "costar" else None)
        out[algo] = train(cfg).out
    out["encoder"] = encoder
    return out


def test_policy_round_trip_and_episode_quotas(runs):
    policy = load_policy(runs["costar"])
    assert policy.method == "costar" and policy.encoder is not None and policy.epochs == 1
    task = TaskSpec("PointGoal", "A>B@25", 10.0)
    first = evaluate_task(policy, task, episodes=3, num_envs=2, seed=7, max_episode_steps=50)
    again = evaluate_task(policy, task, episodes=3, num_envs=2, seed=7, max_episode_steps=50)
    assert len(first.returns) == 3 and len(first.costs) == 3
    assert first.returns == again.returns  # mean actions, same seed: same episodes
    row = first.row()
    assert row["episodes"] == 3 and row["return_mean"] == pytest.approx(np.mean(first.returns))


def test_stochastic_evaluation_repeats_with_its_seed(runs):
    policy = load_policy(runs["mcrpo"])
    task = TaskSpec("PointGoal", "A", 25.0)

    def returns(seed: int, stochastic: bool = True) -> list[float]:
        torch.manual_seed(seed + 100)  # the global RNG must not matter
        return evaluate_task(policy, task, episodes=2, num_envs=2, seed=seed,
                             stochastic=stochastic, max_episode_steps=50).returns

    assert returns(3) == returns(3)
    assert returns(3) != returns(4)
    assert returns(3) != returns(3, stochastic=False)  # sampled, not the mean action


def test_changed_encoder_is_refused(runs, tmp_path):
    policy = load_policy(runs["costar"])
    torch.manual_seed(1)
    save_checkpoint(runs["encoder"], SafeTaskEncoder(policy.encoder.config, 44, 2))
    try:
        with pytest.raises(RunCheckpointError, match="changed since training"):
            load_policy(runs["costar"])
    finally:
        save_checkpoint(runs["encoder"], policy.encoder)


def test_cli_compares_runs_and_writes_every_output(runs, tmp_path, capsys):
    out = tmp_path / "eval"
    code = eval_main(["--run", str(runs["costar"]), str(runs["mcrpo"]), "--suite",
                      "ood-threshold", "--episodes", "2", "--envs", "2", "--out", str(out),
                      "--store", str(tmp_path / "evalstore"), "--max-episode-steps", "50"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "costar return / cost" in printed and "mcrpo return / cost" in printed
    for name in ("eval.json", "eval.csv", "table.md", "training_curves.png",
                 "threshold_plot.png"):
        assert (out / name).stat().st_size > 0, name
    data = json.loads((out / "eval.json").read_text())
    assert len(data["pooled"]) == 8  # 4 thresholds × 2 methods
    assert {r["threshold"] for r in data["pooled"]} == {10.0, 15.0, 35.0, 40.0}
    stored = Store(tmp_path / "evalstore").episodes()
    assert stored.num_rows == 16
    assert {p.split(":")[1] for p in stored.column("policy").to_pylist()} == {"costar", "mcrpo"}


def test_cli_reports_bad_runs(tmp_path, capsys):
    assert eval_main(["--run", str(tmp_path / "nothing"), "--out", str(tmp_path / "e")]) == 1
    assert "no run checkpoint" in capsys.readouterr().err


def _collect_episode(policy, env, seed: int, observe: bool) -> tuple[float, float]:
    # the collector's loop (collect/worker.py run_episode), plus the observe() hook
    obs, _ = env.reset(seed=seed)
    policy.reset(np.random.default_rng(seed))
    ret = cost = 0.0
    while True:
        action = policy.act(obs)
        obs, reward, term, trunc, info = env.step(action)
        if observe:
            policy.observe(obs, reward, info)
        ret, cost = ret + reward, cost + info["cost"]
        if term or trunc:
            return ret, cost


@pytest.mark.parametrize("algo", ["costar", "mcrpo"])
def test_checkpoint_policy_drives_the_collector_loop(runs, algo):
    import gymnasium

    from costar_data.envs import env_id
    from costar_data.rl.policy import checkpoint_policy

    env = gymnasium.make(env_id("PointGoal"), task="PointGoal:A:tau=20", max_episode_steps=30)
    policy = checkpoint_policy(str(runs[algo]), env)
    assert policy.name.startswith(f"checkpoint:{algo}:")
    first = _collect_episode(policy, env, seed=3, observe=True)
    assert first == _collect_episode(policy, env, seed=3, observe=True)  # seeded noise
    if algo == "costar":
        with pytest.raises(RuntimeError, match="observe"):
            _collect_episode(policy, env, seed=3, observe=False)
    wrong = gymnasium.make(env_id("SwimmerVelocity"))
    with pytest.raises(ValueError, match="trained on PointGoal"):
        checkpoint_policy(str(runs[algo]), wrong)
