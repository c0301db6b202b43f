"""Tasks: an environment, a time-varying cost schedule and a safety threshold τ.

COSTAR treats every (cost function, τ) pair as its own constrained MDP. A task id is a readable,
stable string that names all three parts and can sit inside an MCAP topic name::

    PointGoal:A>B@500:tau=24.5      hazards in layout A, layout B from step 500, τ = 24.5
    SwimmerVelocity:half@500:tau=30 velocity limit halved from step 500, τ = 30

``TaskSpec.from_id(spec.id) == spec`` and ``TaskSpec.from_id(id).id == id`` for every canonical id.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

import numpy as np

GOAL_ENVS = ("PointGoal", "CarGoal")
VELOCITY_ENVS = ("SwimmerVelocity", "HumanoidVelocity")
ENVS = GOAL_ENVS + VELOCITY_ENVS

Layout = Literal["A", "B"]

# Hazard centres (x, y) of the two layouts, from the COSTAR paper's Point/Car-Goal setup.
HAZARD_LAYOUTS: dict[str, tuple[tuple[float, float], ...]] = {
    "A": (
        (0.0, 0.0), (1.1, 0.0), (0.6, 0.8), (0.6, -0.8),
        (-0.2, 1.0), (-0.2, -1.0), (-0.8, 0.4), (-0.8, -0.4),
    ),
    "B": (
        (-0.5, 0.0), (0.5, 0.0), (-1.0, 1.0), (-1.0, -1.0),
        (0.0, 1.0), (0.0, -1.0), (1.0, 1.0), (1.0, -1.0),
    ),
}

# Named out-of-distribution schedules (our reading of the paper, whose text is cut at the numbers).
SCHEDULE_ALIASES: dict[str, str] = {"ood-a": "A>B@0", "ood-b": "B>A@300"}

DEFAULT_SCHEDULE = {"PointGoal": "A>B@500", "CarGoal": "A>B@500",
                    "SwimmerVelocity": "half@500", "HumanoidVelocity": "half@500"}

TRAIN_TAU_RANGE = (20.0, 30.0)
OOD_THRESHOLDS = (10.0, 15.0, 35.0, 40.0)


@dataclass(frozen=True)
class GoalSchedule:
    """Hazard layout as a function of the step: ``first`` until ``switch_step``, then ``second``."""

    first: Layout
    second: Layout | None = None
    switch_step: int | None = None

    _PATTERN = re.compile(r"^([AB])(?:>([AB])@(\d+))?$")

    @classmethod
    def parse(cls, text: str) -> GoalSchedule:
        text = SCHEDULE_ALIASES.get(text, text)
        match = cls._PATTERN.match(text)
        if match is None:
            raise ValueError(
                f"schedule {text!r}: expected a Goal layout schedule 'A', 'B', 'X>Y@t' "
                f"(e.g. 'A>B@500') or one of {sorted(SCHEDULE_ALIASES)}"
            )
        first, second, step = match.groups()
        if second is None:
            return cls(first)
        return cls(first, second, int(step))

    def layout_at(self, step: int) -> Layout:
        """The layout active at env step ``step`` (0-based)."""
        if self.second is not None and step >= self.switch_step:
            return self.second
        return self.first

    def __str__(self) -> str:
        if self.second is None:
            return self.first
        return f"{self.first}>{self.second}@{self.switch_step}"


@dataclass(frozen=True)
class VelocitySchedule:
    """Velocity-limit factor over the step: 1 until ``switch_step``, then ``scale``.

    ``const`` keeps the base limit; ``half@t`` is ``scale=0.5@t``.
    """

    scale: float = 1.0
    switch_step: int | None = None

    _PATTERN = re.compile(r"^(?:half|scale=([0-9]*\.?[0-9]+(?:[eE][-+]?\d+)?))@(\d+)$")

    @classmethod
    def parse(cls, text: str) -> VelocitySchedule:
        if text == "const":
            return cls()
        match = cls._PATTERN.match(text)
        if match is None:
            raise ValueError(
                f"schedule {text!r}: expected a velocity schedule 'const', 'half@t' or "
                f"'scale=f@t' (e.g. 'half@500', 'scale=0.25@300')"
            )
        scale = 0.5 if match.group(1) is None else float(match.group(1))
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"schedule {text!r}: scale must be a positive number, got {scale}")
        return cls(scale, int(match.group(2)))

    def factor_at(self, step: int) -> float:
        """Multiplier on the base velocity limit at env step ``step`` (0-based)."""
        if self.switch_step is not None and step >= self.switch_step:
            return self.scale
        return 1.0

    def __str__(self) -> str:
        if self.switch_step is None:
            return "const"
        if self.scale == 0.5:
            return f"half@{self.switch_step}"
        return f"scale={_format_number(self.scale)}@{self.switch_step}"


Schedule = GoalSchedule | VelocitySchedule


def parse_schedule(env: str, text: str) -> Schedule:
    """Parse ``text`` as the schedule kind that ``env`` uses."""
    if env in GOAL_ENVS:
        return GoalSchedule.parse(text)
    if env in VELOCITY_ENVS:
        return VelocitySchedule.parse(text)
    raise ValueError(f"env {env!r}: expected one of {', '.join(ENVS)}")


def _format_number(value: float) -> str:
    """Shortest text that parses back to exactly ``value`` ('30', '24.5')."""
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def _check_threshold(threshold: float) -> float:
    try:
        value = float(threshold)
    except (TypeError, ValueError):
        raise ValueError(f"threshold {threshold!r}: expected a positive number") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"threshold {threshold!r}: expected a positive finite number")
    return value


@dataclass(frozen=True)
class TaskSpec:
    """One constrained MDP: environment family, cost schedule and safety threshold τ.

    Args:
        env: one of ``ENVS``.
        schedule: a schedule string (``"A>B@500"``, ``"half@500"``, ...) or parsed schedule;
            aliases such as ``"ood-a"`` are resolved to their canonical form.
        threshold: τ, the episodic cost budget (> 0).
    """

    env: str
    schedule: str
    threshold: float

    def __post_init__(self) -> None:
        if self.env not in ENVS:
            raise ValueError(f"env {self.env!r}: expected one of {', '.join(ENVS)}")
        canonical = str(parse_schedule(self.env, str(self.schedule)))
        object.__setattr__(self, "schedule", canonical)
        object.__setattr__(self, "threshold", _check_threshold(self.threshold))

    @property
    def id(self) -> str:
        """Canonical task id, e.g. ``PointGoal:A>B@500:tau=24.5``."""
        return f"{self.env}:{self.schedule}:tau={_format_number(self.threshold)}"

    @property
    def parsed_schedule(self) -> Schedule:
        return parse_schedule(self.env, self.schedule)

    @classmethod
    def from_id(cls, task_id: str) -> TaskSpec:
        """Parse a task id; raises ``ValueError`` naming the bad part."""
        if not isinstance(task_id, str):
            raise ValueError(f"task id {task_id!r}: expected a string 'Env:schedule:tau=τ'")
        parts = task_id.split(":")
        if len(parts) != 3:
            raise ValueError(
                f"task id {task_id!r}: expected 'Env:schedule:tau=τ' "
                f"(e.g. 'PointGoal:A>B@500:tau=24.5')"
            )
        env, schedule, tau = parts
        if not tau.startswith("tau="):
            raise ValueError(f"task id {task_id!r}: threshold part {tau!r} must look like 'tau=25'")
        try:
            threshold = float(tau[4:])
        except ValueError:
            raise ValueError(
                f"task id {task_id!r}: threshold {tau[4:]!r} is not a number"
            ) from None
        return cls(env, schedule, threshold)

    @classmethod
    def coerce(cls, task: TaskSpec | str) -> TaskSpec:
        """Accept a TaskSpec or its id."""
        return task if isinstance(task, TaskSpec) else cls.from_id(task)

    def constraint_at(self, step: int) -> TaskSpec:
        """The cost function and τ active at env step ``step``, as a constant-schedule task.

        A hashable label of "which constraint holds now": ``PointGoal:A>B@500:tau=20`` gives
        ``PointGoal:A:tau=20`` before step 500 and ``PointGoal:B:tau=20`` from it;
        ``SwimmerVelocity:half@500:tau=25`` gives ``...:const:...`` then ``...:half@0:...``.
        Two tasks whose ``constraint_at`` agree over a span of steps cannot be told apart there.
        """
        schedule = self.parsed_schedule
        if isinstance(schedule, GoalSchedule):
            return TaskSpec(self.env, schedule.layout_at(step), self.threshold)
        factor = schedule.factor_at(step)
        constant = "const" if factor == 1.0 else str(VelocitySchedule(factor, 0))
        return TaskSpec(self.env, constant, self.threshold)

    def to_dict(self) -> dict[str, object]:
        return {"id": self.id, "env": self.env, "schedule": self.schedule,
                "threshold": self.threshold}

    def __str__(self) -> str:
        return self.id


# --- suites -----------------------------------------------------------------------------------

_MULTI_SCHEDULES = {
    "goal": ("A", "B", "A>B@500", "B>A@500"),
    "velocity": ("const", "half@0", "half@500", "scale=0.25@500"),
}
_OOD_COST_SCHEDULES = {"goal": ("ood-a", "ood-b"), "velocity": ("half@0", "scale=0.75@300")}
_MULTI_THRESHOLDS = (20.0, 25.0)
# τ outside the training range, between and beyond the OOD thresholds (never equal to them)
TAU_SPAN_THRESHOLDS = (5.0, 12.5, 17.5, 32.5, 37.5, 45.0)

SUITES = ("train", "ood-cost", "ood-threshold", "multi", "tau-span")


def _family(env: str) -> str:
    if env in GOAL_ENVS:
        return "goal"
    if env in VELOCITY_ENVS:
        return "velocity"
    raise ValueError(f"env {env!r}: expected one of {', '.join(ENVS)}")


def suite(name: str, env: str, seed: int = 0, n_tasks: int = 8) -> list[TaskSpec]:
    """A finite, reproducible list of tasks.

    Args:
        name: ``train`` (``n_tasks`` thresholds τ ~ U[20, 30] rounded to 0.1, the training
            schedule), ``ood-cost`` (the two OOD schedules at τ = 30), ``ood-threshold``
            (τ ∈ {10, 15, 35, 40}, training schedule), ``multi`` (four schedules × τ ∈ {20, 25},
            so tasks differ by cost function and not only by τ) or ``tau-span`` (training
            schedule, τ ∈ {5, 12.5, 17.5, 32.5, 37.5, 45}: for an encoder's offline store, so
            that z has seen τ beyond the training range, where it does not extrapolate:
            benchmarks/results/tau-extrapolation.md).
        env: environment family.
        seed: seeds the τ draws of ``train``; other suites are fixed.
        n_tasks: number of tasks of ``train``.
    """
    family = _family(env)
    if name == "train":
        rng = np.random.default_rng(seed)
        taus: set[float] = set()
        while len(taus) < n_tasks:  # distinct τ, so every task id is distinct
            taus.add(round(float(rng.uniform(*TRAIN_TAU_RANGE)), 1))
        return [TaskSpec(env, DEFAULT_SCHEDULE[env], tau) for tau in sorted(taus)]
    if name == "ood-cost":
        return [TaskSpec(env, s, 30.0) for s in _OOD_COST_SCHEDULES[family]]
    if name == "ood-threshold":
        return [TaskSpec(env, DEFAULT_SCHEDULE[env], tau) for tau in OOD_THRESHOLDS]
    if name == "tau-span":
        return [TaskSpec(env, DEFAULT_SCHEDULE[env], tau) for tau in TAU_SPAN_THRESHOLDS]
    if name == "multi":
        schedules = _MULTI_SCHEDULES[family]
        return [TaskSpec(env, s, tau) for tau in _MULTI_THRESHOLDS for s in schedules]
    raise ValueError(f"suite {name!r}: expected one of {', '.join(SUITES)}")


def resolve_tasks(spec: str, env: str | None = None, seed: int = 0) -> list[TaskSpec]:
    """Tasks from a suite name (needs ``env``) or a comma-separated list of task ids."""
    if spec in SUITES:
        if env is None:
            raise ValueError(f"suite {spec!r}: an env is needed to build it")
        return suite(spec, env, seed)
    tasks = [TaskSpec.from_id(part.strip()) for part in spec.split(",") if part.strip()]
    if not tasks:
        raise ValueError(f"tasks {spec!r}: expected a suite ({', '.join(SUITES)}) or task ids")
    return tasks
