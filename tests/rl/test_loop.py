"""The online loop on real MuJoCo envs and a real store: segments, tags, frozen encoder, baselines,
finetuning and CLI. Runs are tiny: 2 envs, 100-step episodes, a 1-layer encoder."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest
import torch
from tiny_runs import TINY_EPOCH as EPOCH
from tiny_runs import tiny_loop

import costar_data.rl.loop as loop_module
import costar_data.rl.rollout.runner as runner_module
import costar_data.rl.rollout.worker as worker_module
from costar_data.collect import Recipe, collect_all
from costar_data.encoder import load
from costar_data.rl.cli import main as finetune_main
from costar_data.rl.finetune import EncoderFinetuner
from costar_data.rl.loop import config_from_dict, train
from costar_data.rl.policy import load_policy
from costar_data.rl.rollout.context import BudgetRateContext
from costar_data.rl.run.checkpoint import RunCheckpointError, load_checkpoint
from costar_data.store import Store
from costar_data.store.verify import verify_store


def test_costar_frozen_run_writes_verified_tagged_segments(tmp_path, encoder_path, monkeypatch):
    loaded = []

    def spy(*args, **kwargs):
        loaded.append(load(*args, **kwargs))
        return loaded[-1]

    monkeypatch.setattr(loop_module, "load_encoder", spy)
    result = train(tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path)))

    assert result.epochs == 2 and result.env_steps == 2 * EPOCH
    assert all(r.problem is None for r in verify_store(tmp_path / "store"))
    assert not list((tmp_path / "store" / "segments").glob("*.partial"))
    episodes = Store(tmp_path / "store").episodes()
    assert sorted(set(episodes.column("segment").to_pylist())) == sorted(result.segments)
    assert episodes.num_rows == 8  # 2 epochs × 2 envs × 2 episodes
    assert set(episodes.column("generation").to_pylist()) == {1, 2}
    assert set(episodes.column("encoder_hash").to_pylist()) == {loaded[0].hash}
    policies = set(episodes.column("policy").to_pylist())
    assert len(policies) == 1 and policies.pop().startswith("costar:run-")
    assert set(episodes.column("steps").to_pylist()) == {100}

    # frozen: the encoder the loop used is bit-identical to the checkpoint it loaded
    fresh = load(encoder_path)
    for name, tensor in fresh.state_dict().items():
        assert torch.equal(loaded[0].state_dict()[name], tensor), name

    with (tmp_path / "run" / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert {"charts/ep_cost", "charts/violation_rate", "charts/cost_step_fraction"} <= set(rows[0])
    # where each epoch's time went, so a long run's split can be read off its log
    for row in rows:
        spent = {k[len("time/"):]: float(v) for k, v in row.items() if k.startswith("time/")}
        assert {"env", "encoder", "policy", "rollout", "update", "checkpoint"} <= set(spent)
        assert spent["env"] > 0 and spent["encoder"] > 0 and spent["update"] > 0
        assert spent["env"] + spent["encoder"] + spent["policy"] <= spent["rollout"]
        assert spent["rollout"] + spent["update"] < 1 / float(row["charts/steps_per_s"]) * EPOCH
    assert float(rows[0]["time/checkpoint"]) == 0 < float(rows[1]["time/checkpoint"])
    assert sum(float(r["time/update"]) for r in rows) == pytest.approx(result.timings["update"])
    assert list((tmp_path / "run" / "tb").glob("events.out.tfevents.*"))
    state = load_checkpoint(result.checkpoint)
    assert state["epoch"] == 2 and state["segments"] == result.segments


@pytest.mark.parametrize("algo,column", [("mcrpo", "charts/cost_step_fraction"),
                                         ("mcup", "charts/lagrange_multiplier")])
def test_baselines_run_on_threshold_context(tmp_path, algo, column):
    result = train(tiny_loop(tmp_path, algo=algo, env="SwimmerVelocity", steps=EPOCH))
    assert column in result.last
    state = load_checkpoint(result.checkpoint)
    assert state["dims"]["context"] == 1
    episodes = Store(tmp_path / "store").episodes()
    assert episodes.num_rows == 4
    assert set(episodes.column("encoder_hash").to_pylist()) <= {None, ""}


def test_costar_with_tau_input_acts_on_z_and_tau(tmp_path, encoder_path):
    result = train(tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), tau_input=True,
                        steps=EPOCH))
    z_dim = load(encoder_path).config.z_dim
    assert load_checkpoint(result.checkpoint)["dims"]["context"] == z_dim + 1
    trained = load_policy(tmp_path / "run")  # evaluation rebuilds the same context
    assert trained.config.tau_input and trained.context(2).dim == z_dim + 1
    with pytest.raises(ValueError, match="tau_input"):
        tiny_loop(tmp_path, algo="mcrpo", tau_input=True)


def test_budget_input_trains_and_evaluates_on_the_budget(tmp_path, encoder_path):
    train(tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget", steps=EPOCH))
    trained = load_policy(tmp_path / "run")  # evaluation rebuilds the same context
    assert trained.config.threshold_input == "budget"
    assert type(trained.context(2)).__name__ == "BudgetContext"
    with pytest.raises(ValueError, match="add --tau-input to give it the budget beside z"):
        tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), threshold_input="budget")
    with pytest.raises(ValueError,
                       match="threshold_input 'left': expected one of tau, budget, budget-rate"):
        tiny_loop(tmp_path, algo="mcrpo", threshold_input="left")


def test_saute_reward_trains_on_the_budget_and_says_what_it_needs(tmp_path, monkeypatch):
    shaped = []  # the rollout reshapes every step's reward with the run's unsafe reward
    reshape = runner_module.saute_reward
    monkeypatch.setattr(runner_module, "saute_reward",
                        lambda r, left, c, how: shaped.append(how) or reshape(r, left, c, how))
    result = train(tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget",
                        reward_shaping="saute", unsafe_reward=-0.1, overspent_cost=0.5,
                        steps=EPOCH))
    assert result.env_steps >= EPOCH
    assert len(shaped) * 2 >= EPOCH  # _cfg runs 2 envs
    assert set(shaped) == {runner_module.SauteShaping(-0.1, 0.5)}
    config = load_policy(tmp_path / "run").config
    assert (config.reward_shaping, config.unsafe_reward, config.overspent_cost) == (
        "saute", -0.1, 0.5)
    old = config.to_dict()  # a run from before the options reads as unshaped
    del old["reward_shaping"], old["unsafe_reward"], old["overspent_cost"]
    assert (config_from_dict(old).reward_shaping, config_from_dict(old).overspent_cost) == (
        "none", 0.0)
    with pytest.raises(ValueError, match="saute: the reward then depends on the budget left"):
        tiny_loop(tmp_path, algo="mcrpo", reward_shaping="saute")
    rate = train(tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget-rate",
                      reward_shaping="saute", steps=EPOCH, out=str(tmp_path / "rate")))
    assert rate.env_steps >= EPOCH  # Sauté's reward on the budget per step left
    context = load_policy(tmp_path / "rate").context(2)  # what costar-eval acts on
    assert isinstance(context, BudgetRateContext) and context.episode_steps == 100
    with pytest.raises(ValueError, match=r"unsafe_reward 1\.0: expected 0 or below"):
        tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget", reward_shaping="saute",
             unsafe_reward=1.0)
    with pytest.raises(ValueError, match=r"overspent_cost -1\.0: expected 0 or above"):
        tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget", reward_shaping="saute",
             overspent_cost=-1.0)
    with pytest.raises(ValueError, match="they shape Sauté's reward; add --reward-shaping saute"):
        tiny_loop(tmp_path, algo="mcrpo", overspent_cost=1.0)


@pytest.mark.parametrize("source", ["other-env", "held", "held-until-moved"])
def test_diagnostic_z_sources_train_and_evaluate_with_the_same_view(tmp_path, encoder_path,
                                                                    source):
    train(tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), z_source=source,
               steps=EPOCH))
    trained = load_policy(tmp_path / "run")
    assert trained.config.z_source == source
    assert type(trained.context(2)).__name__ == {"other-env": "OtherEnvZ", "held": "HeldZ",
                                               "held-until-moved": "HeldUntilMovedZ"}[source]
    with pytest.raises(ValueError, match="only --algo costar"):
        tiny_loop(tmp_path, algo="mcrpo", z_source=source)
    with pytest.raises(ValueError, match="evaluation curve needs at least 2 envs"):
        tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), z_source="other-env",
             eval_tasks=1, eval_episodes=1)
    with pytest.raises(ValueError, match="held: needs --encoder-mode frozen"):
        tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), z_source="held",
             encoder_mode="finetune")
    with pytest.raises(ValueError, match=r"z_hold_radius -1.0: expected a distance > 0"):
        tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), z_source=source,
             z_hold_radius=-1.0)


def test_z_dropout_trains_on_dropped_z_and_evaluates_on_the_own(tmp_path, encoder_path,
                                                                monkeypatch):
    """--z-dropout 0.5: the training rollouts' context is DroppedZ, the saved policy's (what
    costar-eval and the evaluation curve act on) the env's own z."""
    built = []
    make = loop_module.make_context
    monkeypatch.setattr(loop_module, "make_context",
                        lambda *args: built.append(make(*args)) or built[-1])
    train(tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), z_dropout=0.5,
                    steps=EPOCH))
    assert type(built[0]).__name__ == "DroppedZ" and built[0].p == 0.5
    trained = load_policy(tmp_path / "run")
    assert trained.config.z_dropout == 0.5
    assert type(trained.context(2)).__name__ == "WindowContext"
    with pytest.raises(ValueError, match="z_dropout: drops an env's own z"):
        tiny_loop(tmp_path, algo="mcrpo", z_dropout=0.5)
    with pytest.raises(ValueError, match=r"z_dropout 1.0: expected a probability in \[0, 1\)"):
        tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), z_dropout=1.0)


def test_budget_low_draws_training_budgets_and_evaluates_at_tau(tmp_path, monkeypatch):
    """--budget-low 0.3 with Sauté's reward: the training rollouts' episodes start below τ,
    and the saved config keeps the setting, a resume key (evaluation's stepper draws nothing:
    tests/rl/rollout/test_runner.py)."""
    steppers = []
    make = worker_module.EnvStepper
    monkeypatch.setattr(worker_module, "EnvStepper",
                        lambda *a, **k: steppers.append(make(*a, **k)) or steppers[-1])
    train(tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget", reward_shaping="saute",
                    budget_low=0.3, steps=EPOCH))
    recorder = steppers[0].recorder
    assert recorder.budget_low == 0.3
    assert np.all(recorder.budgets() < recorder.thresholds())
    config = load_policy(tmp_path / "run").config
    assert config.budget_low == 0.3
    old = config.to_dict()
    del old["budget_low"]
    assert config_from_dict(old).budget_low == 1.0  # a run from before it: budgets at τ
    with pytest.raises(RunCheckpointError, match=r"saved budget_low=0\.3, this run has 1\.0"):
        train(tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget",
                        reward_shaping="saute", resume=True, steps=2 * EPOCH))
    with pytest.raises(ValueError, match="budget_low: draws the budget of Sauté's reward"):
        tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget", budget_low=0.3)
    with pytest.raises(ValueError, match=r"budget_low -0\.5: expected a fraction of τ in \[0, 1\]"):
        tiny_loop(tmp_path, algo="mcrpo", threshold_input="budget", reward_shaping="saute",
                  budget_low=-0.5)


def test_no_critic_z_trains_critics_on_the_budget_and_loads_back(tmp_path, encoder_path):
    """--no-critic-z with --tau-input: the saved policy's critics read (s, budget), its actor
    (s, z, budget); a checkpoint keeps the sizes, so costar-eval rebuilds the same networks."""
    result = train(tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), tau_input=True,
                             critic_z=False, steps=EPOCH))
    trained = load_policy(result.out)
    obs, context = trained.ac.obs_dim, trained.ac.context_dim
    assert trained.config.critic_z is False and trained.ac.critic_skip == context - 1
    assert trained.ac.cost_critic.net[0].in_features == obs + 1
    assert trained.ac.actor.mean[0].in_features == obs + context
    with pytest.raises(ValueError, match="critic_z: only --algo costar"):
        tiny_loop(tmp_path, algo="mcrpo", critic_z=False)


def test_finetune_trains_encoder_and_tags_each_epoch(tmp_path, encoder_path):
    cfg = tiny_loop(tmp_path, algo="costar", encoder=str(encoder_path), encoder_mode="finetune",
               finetune_steps=3, finetune_groups=2, suite="multi")
    result = train(cfg)
    saved = tmp_path / "run" / "encoders" / "epoch_0001.pt"
    tuned = load(saved)
    original = load(encoder_path)
    assert any(not torch.equal(a, b) for a, b in
               zip(tuned.state_dict().values(), original.state_dict().values(), strict=True))
    episodes = Store(tmp_path / "store").episodes()
    by_generation = dict(zip(episodes.column("generation").to_pylist(),
                             episodes.column("encoder_hash").to_pylist(), strict=True))
    assert by_generation[1] == original.hash
    assert by_generation[2] == tuned.hash  # epoch 2 acted with the encoder finetuned in epoch 1
    assert result.encoder_hash == load(tmp_path / "run" / "encoders" / "epoch_0002.pt").hash
    assert "encoder/loss" in result.last


def test_refuses_to_overwrite_or_resume_mismatched(tmp_path):
    train(tiny_loop(tmp_path, algo="mcrpo", steps=EPOCH))
    with pytest.raises(RunCheckpointError, match="--resume"):
        train(tiny_loop(tmp_path, algo="mcrpo", steps=EPOCH))
    with pytest.raises(RunCheckpointError, match="algo"):
        train(tiny_loop(tmp_path, algo="mcup", steps=2 * EPOCH, resume=True))
    with pytest.raises(RunCheckpointError, match="store"):
        train(tiny_loop(tmp_path, algo="mcrpo", steps=2 * EPOCH, resume=True,
                   store=str(tmp_path / "other-store")))
    # the same shapes, another meaning: a budget input on a run trained on τ
    with pytest.raises(RunCheckpointError, match="threshold_input='tau'"):
        train(tiny_loop(tmp_path, algo="mcrpo", steps=2 * EPOCH, resume=True,
                   threshold_input="budget"))


def test_resume_accepts_the_same_store_spelled_another_way(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    train(tiny_loop(tmp_path, algo="mcrpo", steps=EPOCH, store="store"))  # relative
    result = train(tiny_loop(tmp_path, algo="mcrpo", steps=2 * EPOCH, resume=True,
                        store=str(tmp_path / "store")))  # absolute: the same directory
    assert result.epochs == 2


def test_costar_needs_an_encoder(tmp_path):
    with pytest.raises(ValueError, match="--encoder"):
        tiny_loop(tmp_path, algo="costar")


def test_cli_runs_and_reports_bad_input(tmp_path, capsys):
    args = ["--store", str(tmp_path / "store"), "--algo", "mcrpo", "--steps", str(EPOCH),
            "--envs", "2", "--out", str(tmp_path / "run"), "--no-progress",
            "--max-episode-steps", "100", "--steps-per-epoch", str(EPOCH),
            "--update-iters", "1", "--hidden-sizes", "16", "16"]
    assert finetune_main(args) == 0
    assert "1 epochs, 400 env steps" in capsys.readouterr().out
    assert finetune_main([*args, "--encoder", str(tmp_path / "missing.pt"), "--algo", "costar",
                          "--out", str(tmp_path / "run2")]) == 1
    assert "missing.pt" in capsys.readouterr().err


def test_console_script_help():
    out = subprocess.run([sys.executable, "-m", "costar_data.rl.cli", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "--encoder-mode" in out and "--target-kl" in out and "OnCRPO.yaml" in out


def test_finetune_run_resumes_with_its_finetuned_encoder(tmp_path, encoder_path):
    base = {"algo": "costar", "encoder": str(encoder_path), "encoder_mode": "finetune",
            "finetune_steps": 2, "finetune_groups": 2, "suite": "multi"}
    train(tiny_loop(tmp_path, steps=EPOCH, **base))
    tuned = load(tmp_path / "run" / "encoders" / "epoch_0001.pt")
    result = train(tiny_loop(tmp_path, steps=2 * EPOCH, resume=True, **base))
    assert result.epochs == 2 and load_checkpoint(result.checkpoint)["epoch"] == 2
    episodes = Store(tmp_path / "store").episodes()
    second = episodes.filter(episodes.column("generation").to_numpy() == 2)
    # the resumed epoch acted with the encoder epoch 1 had finetuned, not the original
    assert set(second.column("encoder_hash").to_pylist()) == {tuned.hash}
    with (tmp_path / "run" / "progress.csv").open() as f:
        assert [int(r["epoch"]) for r in csv.DictReader(f)] == [1, 2]


def test_finetuner_reads_only_the_segments_added_since_its_last_epoch(tmp_path, encoder_path):
    recipe = {"env": "PointGoal", "tasks": ("PointGoal:A:tau=20", "PointGoal:B:tau=25"),
              "episodes": 2, "store": str(tmp_path / "store")}
    collect_all(Recipe(**recipe), progress=False)
    store = Store(tmp_path / "store")
    finetuner = EncoderFinetuner(load(encoder_path), store, steps=1, lr=1e-4, groups=2, seed=0)
    first = finetuner.epoch(0)
    chunks = store.read_stats.chunks
    assert first["encoder/tasks"] == 2.0 and chunks == 4  # one chunk per episode

    assert finetuner.epoch(1)["encoder/tasks"] == 2.0
    assert store.read_stats.chunks == chunks  # nothing new: nothing read
    collect_all(Recipe(**recipe | {"seed": 1, "episodes": 1,
                                   "tasks": ("PointGoal:B:tau=25", "PointGoal:A>B@500:tau=30")}),
                progress=False)
    third = finetuner.epoch(2)
    assert store.read_stats.chunks == chunks + 2  # only the new segment's two episodes
    assert third["encoder/tasks"] == 3.0
    assert finetuner._sampler is not None and finetuner._sampler.steps("train") == 6 * 1000


def test_finetuner_waits_for_a_new_tasks_second_episode_under_constraint_labels(tmp_path,
                                                                                encoder_path):
    """Constraint labels draw a positive from another episode than its anchor, so a task the
    loop meets for the first time (one episode in the store) cannot be in an InfoNCE problem
    yet: it joins from its second episode on instead of stopping the run (which it did at
    seed 1 of the 1M study, whose train tasks are not the offline store's)."""
    encoder = load(encoder_path)
    encoder.labels = "constraint"
    recipe = {"env": "PointGoal", "tasks": ("PointGoal:A:tau=20", "PointGoal:B:tau=25"),
              "episodes": 2, "store": str(tmp_path / "store")}
    collect_all(Recipe(**recipe), progress=False)
    store = Store(tmp_path / "store")
    finetuner = EncoderFinetuner(encoder, store, steps=2, lr=1e-4, groups=2, seed=0)
    assert np.isfinite(finetuner.epoch(0)["encoder/loss"])
    new_task = {"tasks": ("PointGoal:A>B@500:tau=30",), "episodes": 1}
    collect_all(Recipe(**recipe | new_task | {"seed": 1}), progress=False)
    one = finetuner.epoch(1)  # A:tau=30 and B:tau=30 have one episode each
    assert one["encoder/tasks"] == 3.0 and one["encoder/labels"] == 2.0
    assert np.isfinite(one["encoder/loss"])
    collect_all(Recipe(**recipe | new_task | {"seed": 2}), progress=False)
    assert finetuner.epoch(2)["encoder/labels"] == 4.0
