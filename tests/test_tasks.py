"""Task ids, schedules and suites: the contract every log and checkpoint relies on."""

import math

import pytest

from costar_data.tasks import (
    ENVS,
    HAZARD_LAYOUTS,
    SUITES,
    GoalSchedule,
    TaskSpec,
    VelocitySchedule,
    resolve_tasks,
    suite,
)


@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("name", SUITES)
def test_suite_ids_round_trip_and_are_distinct(env: str, name: str) -> None:
    tasks = suite(name, env)
    ids = [t.id for t in tasks]
    assert len(set(ids)) == len(ids)
    for task in tasks:
        assert TaskSpec.from_id(task.id) == task
        assert TaskSpec.from_id(task.id).id == task.id
        assert "/" not in task.id  # it becomes one MCAP topic path segment


def test_train_suite_is_seeded_and_in_range() -> None:
    a, b = suite("train", "PointGoal", seed=3), suite("train", "PointGoal", seed=3)
    assert a == b and len(a) == 8
    assert suite("train", "PointGoal", seed=4) != a
    assert all(20.0 <= t.threshold <= 30.0 and t.schedule == "A>B@500" for t in a)


def test_named_suites_follow_the_paper() -> None:
    assert [t.id for t in suite("ood-cost", "CarGoal")] == [
        "CarGoal:A>B@0:tau=30", "CarGoal:B>A@300:tau=30"]
    assert [t.threshold for t in suite("ood-threshold", "SwimmerVelocity")] == [10, 15, 35, 40]
    span = suite("tau-span", "SwimmerVelocity")  # τ the policy never trains on, for an encoder
    assert all(not 20 <= t.threshold <= 30 and t.threshold not in (10, 15, 35, 40) for t in span)
    multi = suite("multi", "PointGoal")
    by_tau: dict[float, set[str]] = {}
    for t in multi:
        by_tau.setdefault(t.threshold, set()).add(t.schedule)
    assert all(len(schedules) >= 2 for schedules in by_tau.values())  # differ by cost function


def test_goal_schedule_switches_at_step() -> None:
    schedule = GoalSchedule.parse("A>B@500")
    assert [schedule.layout_at(t) for t in (0, 499, 500, 999)] == ["A", "A", "B", "B"]
    assert GoalSchedule.parse("B").layout_at(900) == "B"
    assert str(GoalSchedule.parse("ood-b")) == "B>A@300"
    assert len(HAZARD_LAYOUTS["A"]) == len(HAZARD_LAYOUTS["B"]) == 8


def test_velocity_schedule_forms() -> None:
    assert VelocitySchedule.parse("half@500").factor_at(499) == 1.0
    assert VelocitySchedule.parse("half@500").factor_at(500) == 0.5
    assert VelocitySchedule.parse("const").factor_at(10_000) == 1.0
    assert VelocitySchedule.parse("scale=0.25@300").factor_at(300) == 0.25
    assert str(VelocitySchedule.parse("scale=0.5@7")) == "half@7"  # one canonical spelling


def test_aliases_and_numbers_canonicalise() -> None:
    task = TaskSpec("PointGoal", "ood-a", 30.0)
    assert task.id == "PointGoal:A>B@0:tau=30"
    assert TaskSpec.from_id("PointGoal:A:tau=24.50").id == "PointGoal:A:tau=24.5"
    assert resolve_tasks("PointGoal:A:tau=20, CarGoal:B:tau=5") == [
        TaskSpec("PointGoal", "A", 20), TaskSpec("CarGoal", "B", 5)]


@pytest.mark.parametrize(
    ("bad", "names"),
    [
        ("Nope:A:tau=20", "env 'Nope'"),
        ("PointGoal:C:tau=20", "schedule 'C'"),
        ("PointGoal:A>B:tau=20", "schedule 'A>B'"),
        ("SwimmerVelocity:A:tau=20", "schedule 'A'"),
        ("SwimmerVelocity:scale=0@5:tau=20", "scale"),
        ("PointGoal:A:tau=0", "threshold"),
        ("PointGoal:A:tau=-3", "threshold"),
        ("PointGoal:A:tau=nan", "threshold"),
        ("PointGoal:A:tau=inf", "threshold"),
        ("PointGoal:A:tau=abc", "threshold"),
        ("PointGoal:A:t=20", "threshold part"),
        ("PointGoal:A", "expected 'Env:schedule:tau="),
    ],
)
def test_bad_ids_name_the_bad_part(bad: str, names: str) -> None:
    with pytest.raises(ValueError, match=names.replace("(", r"\(")):
        TaskSpec.from_id(bad)


def test_bad_suite_and_threshold_values() -> None:
    with pytest.raises(ValueError, match="suite 'nope'"):
        suite("nope", "PointGoal")
    with pytest.raises(ValueError, match="threshold"):
        TaskSpec("PointGoal", "A", math.nan)
