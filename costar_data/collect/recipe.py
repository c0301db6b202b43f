"""Dataset recipes: what to collect, as a TOML file under ``datasets/`` or as CLI flags.

A recipe names an env, a suite (or explicit task ids), episodes per task, a policy and a seed::

    env = "PointGoal"
    suite = "train"          # or tasks = ["PointGoal:A:tau=20", ...]
    episodes = 20            # per task
    policy = "goal-seeker"
    seed = 0
    workers = 2
    backend = "local"        # or "ray" (address = "" starts a private local Ray instance)
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from costar_data.collect.policies import check_policy, default_policy
from costar_data.envs import EPISODE_STEPS
from costar_data.tasks import ENVS, SUITES, TaskSpec, suite

BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class Recipe:
    """Everything that determines a collected dataset (recorded in every segment's metadata)."""

    env: str = field(default="PointGoal", metadata={
        "help": "environment family: PointGoal, CarGoal, SwimmerVelocity or HumanoidVelocity"})
    suite: str = field(default="train", metadata={
        "help": "task suite: train, ood-cost, ood-threshold, multi or tau-span (ignored when "
                "tasks given)"})
    tasks: tuple[str, ...] = field(default=(), metadata={
        "help": "explicit task ids, comma-separated on the CLI; they replace the suite"})
    n_tasks: int = field(default=8, metadata={
        "help": "number of tasks of the train suite (τ ~ U[20, 30], drawn with the seed)"})
    episodes: int = field(default=3, metadata={"help": "episodes collected per task"})
    policy: str = field(default="", metadata={
        "help": "behaviour policy: random, goal-seeker (Goal envs), gait (Velocity envs) or "
                "checkpoint:PATH; empty = the env family's scripted default"})
    seed: int = field(default=0, metadata={
        "help": "seeds the suite and every episode (episode seeds ignore the worker count)"})
    workers: int = field(default=1, metadata={
        "help": "collector processes; each writes its own segment"})
    backend: str = field(default="local", metadata={
        "help": "where the workers run: local (processes on this machine) or ray (tasks on a "
                "Ray cluster; needs the ray extra and a store every node can see)"})
    address: str = field(default="", metadata={
        "help": "Ray cluster to join (ray backend): auto, or the head's HOST:PORT; empty = "
                "RAY_ADDRESS if set, else a private Ray instance on this machine's loopback"})
    store: str = field(default="", metadata={
        "help": "store directory (created if missing; a present one gets only the episodes "
                "it lacks, see --add); empty = datasets/<name>"})
    name: str = field(default="default", metadata={
        "help": "dataset name (a recipe file's stem by default)"})

    def __post_init__(self) -> None:
        if self.env not in ENVS:
            raise ValueError(f"env {self.env!r}: expected one of {', '.join(ENVS)}")
        if not self.tasks and self.suite not in SUITES:
            raise ValueError(f"suite {self.suite!r}: expected one of {', '.join(SUITES)}")
        for key in ("episodes", "workers", "n_tasks"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{key} {value!r}: expected a positive integer")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed {self.seed!r}: expected a non-negative integer")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend {self.backend!r}: expected one of {', '.join(BACKENDS)}")
        if self.address and self.backend != "ray":
            raise ValueError(f"address {self.address!r}: only used with backend = 'ray'")
        policy = self.policy or default_policy(self.env)
        check_policy(policy, self.env)
        object.__setattr__(self, "policy", policy)
        for task in self.task_specs():
            if task.env != self.env:
                raise ValueError(f"task {task.id!r}: belongs to {task.env}, not env {self.env!r}")
            switch = task.parsed_schedule.switch_step
            if switch is not None and switch >= EPISODE_STEPS:
                raise ValueError(f"task {task.id!r}: its schedule switches at step {switch}, "
                                 f"after the {EPISODE_STEPS}-step episode ends; expected a "
                                 f"switch step below {EPISODE_STEPS}")

    def task_specs(self) -> list[TaskSpec]:
        """The tasks to collect, in a fixed order."""
        if self.tasks:
            return [TaskSpec.from_id(t) for t in self.tasks]
        return suite(self.suite, self.env, seed=self.seed, n_tasks=self.n_tasks)

    @property
    def store_path(self) -> Path:
        return Path(self.store) if self.store else Path("datasets") / self.name

    def to_dict(self) -> dict[str, object]:
        data = asdict(self)
        data["tasks"] = list(self.tasks)
        return data

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: object) -> Recipe:
        """Load a recipe file; ``overrides`` (CLI flags that were given) win over its keys."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"{path}: recipe file not found") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"{path}: not valid TOML ({error})") from None
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{path}: unknown key {unknown[0]!r}; expected {sorted(known)}")
        data.setdefault("name", path.stem)
        data.update({k: v for k, v in overrides.items() if v is not None})
        if "tasks" in data:
            if not isinstance(data["tasks"], list | tuple):
                raise ValueError(f"{path}: tasks must be a list of task ids")
            data["tasks"] = tuple(data["tasks"])
        try:
            return cls(**data)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{path}: {error}") from None
