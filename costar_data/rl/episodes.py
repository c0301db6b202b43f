"""Per-env episode accumulation for the store, and the recent-episode statistics behind the
constraint decisions of CRPO and CUP.

The recorder keeps each env's current episode in preallocated arrays (one vectorised write per
step for all envs) and hands back a store ``EpisodeData`` when the episode ends. Recorded are
the transitions as the env saw them: the action after clipping to the action space, and the true
last observation of an episode (``final_obs``), not the next episode's first.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from costar_data.store import EpisodeData
from costar_data.tasks import TaskSpec


@dataclass(frozen=True)
class EpisodeStats:
    """Totals of one finished episode."""

    task_id: str
    ret: float  # undiscounted return
    cost: float  # undiscounted episodic cost
    threshold: float  # the task's τ
    length: int

    @property
    def violated(self) -> bool:
        return self.cost > self.threshold


class EpisodeRecorder:
    """Accumulates the running episode of each of N envs.

    Args:
        num_envs: N.
        obs_dim, act_dim: sizes of one env.
        max_steps: the envs' episode limit (their TimeLimit); a longer episode is an error.
        policy: policy id stored with every episode.
        task_index: task id → index (the suite's order); ``task_indices`` then gives each env's
            current task as an int, which the rollout keeps per step for per-task decisions.
        budget_low: each episode's budget starts at τ·u, u ~ U[``budget_low``, 1] drawn per
            episode (training with ``--budget-low``); 1, the task's τ.
        seed: seeds those draws.
    """

    def __init__(self, num_envs: int, obs_dim: int, act_dim: int, max_steps: int,
                 policy: str, task_index: Mapping[str, int] | None = None,
                 budget_low: float = 1.0, seed: int | None = None) -> None:
        if not 0.0 <= budget_low <= 1.0:
            raise ValueError(f"budget_low {budget_low}: expected a fraction of τ in [0, 1]")
        self.policy = policy
        self.budget_low = budget_low
        self._draws = np.random.default_rng(seed)
        self._budget = np.zeros(num_envs, np.float32)  # each env's episode budget at its start
        self.task_index = dict(task_index or {})
        self.task_indices = np.full(num_envs, -1, np.int64)  # -1: not in ``task_index``
        self.max_steps = max_steps
        self._rows = np.arange(num_envs)
        self._t = np.zeros(num_envs, np.int64)
        self._spent = np.zeros(num_envs, np.float64)  # each env's episode cost so far
        self._obs = np.zeros((num_envs, max_steps, obs_dim), np.float32)
        self._next_obs = np.zeros_like(self._obs)
        self._action = np.zeros((num_envs, max_steps, act_dim), np.float32)
        self._reward = np.zeros((num_envs, max_steps), np.float32)
        self._cost = np.zeros((num_envs, max_steps), np.float32)
        self._terminated = np.zeros((num_envs, max_steps), bool)
        self._truncated = np.zeros((num_envs, max_steps), bool)
        self.tasks: list[TaskSpec | None] = [None] * num_envs

    def start(self, envs: np.ndarray, task_ids: Sequence[str]) -> None:
        """Envs in the bool mask ``envs`` begin an episode of ``task_ids[i]`` (reset info)."""
        for i in np.flatnonzero(envs):
            self.tasks[i] = TaskSpec.from_id(str(task_ids[i]))
            self.task_indices[i] = self.task_index.get(self.tasks[i].id, -1)
            self._t[i] = 0
            self._spent[i] = 0.0
            self._budget[i] = self.tasks[i].threshold * self._draws.uniform(self.budget_low, 1.0)

    def thresholds(self) -> np.ndarray:
        """τ of each env's current task, ``[N]`` float32."""
        return np.array([t.threshold if t else 0.0 for t in self.tasks], np.float32)

    def budgets(self) -> np.ndarray:
        """The budget each env's current episode started with, ``[N]`` float32: its task's τ,
        or less where ``budget_low`` < 1 drew a lower one."""
        return self._budget.copy()

    def budget_left(self) -> np.ndarray:
        """Budget − (cost so far) of each env's current episode, ``[N]`` float64: below zero
        once the episode has spent more than its budget."""
        return self._budget - self._spent

    def record(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
               next_obs: np.ndarray, cost: np.ndarray, terminated: np.ndarray,
               truncated: np.ndarray) -> None:
        """One step of every env (``[N, ...]`` arrays)."""
        t = self._t
        if int(t.max()) >= self.max_steps:
            env = int(np.argmax(t))
            raise RuntimeError(f"env {env}: episode longer than max_steps={self.max_steps}")
        rows = self._rows
        self._obs[rows, t] = obs
        self._next_obs[rows, t] = next_obs
        self._action[rows, t] = action
        self._reward[rows, t] = reward
        self._cost[rows, t] = cost
        self._spent += cost
        self._terminated[rows, t] = terminated
        self._truncated[rows, t] = truncated
        self._t += 1

    def finish(self, done: np.ndarray, generation: int) -> list[tuple[EpisodeData, EpisodeStats]]:
        """The episodes of envs in the bool mask ``done``, as store records and totals."""
        out = []
        for i in np.flatnonzero(done):
            task = self.tasks[i]
            if task is None:
                raise RuntimeError(f"env {i}: episode ended before it was started")
            n = int(self._t[i])
            data = EpisodeData(
                task_id=task.id, obs=self._obs[i, :n].copy(), action=self._action[i, :n].copy(),
                reward=self._reward[i, :n].copy(), next_obs=self._next_obs[i, :n].copy(),
                cost=self._cost[i, :n].copy(), threshold=np.full(n, task.threshold, np.float32),
                terminated=self._terminated[i, :n].copy(), truncated=self._truncated[i, :n].copy(),
                policy=self.policy, generation=generation,
            )
            stats = EpisodeStats(task.id, float(data.reward.sum(dtype=np.float64)),
                                 float(data.cost.sum(dtype=np.float64)), task.threshold, n)
            out.append((data, stats))
            self._t[i] = 0
        return out


def mean_known(cost_excess: np.ndarray) -> float:
    """Mean of a ``cost_excess`` vector over the tasks that have finished episodes (NaN if none
    has), for the logs."""
    known = np.asarray(cost_excess, np.float64)
    known = known[np.isfinite(known)]
    return float(known.mean()) if known.size else float("nan")


class RecentEpisodes:
    """Recent finished episodes: the last ``window`` of all tasks (OmniSafe's Metrics/EpCost
    window, the pooled decision and the progress summary) and the last ``task_window`` of each
    task id (the per-task decisions)."""

    def __init__(self, window: int, task_window: int) -> None:
        self.window, self.task_window = window, task_window
        self.episodes: deque[EpisodeStats] = deque(maxlen=window)
        self.by_task: dict[str, deque[EpisodeStats]] = {}

    def add(self, stats: EpisodeStats) -> None:
        self.episodes.append(stats)
        self.by_task.setdefault(stats.task_id, deque(maxlen=self.task_window)).append(stats)

    def cost_excess(self, task_ids: Sequence[str], rule: str) -> np.ndarray:
        """Recent mean of (cost − own τ) per task, ``[len(task_ids)]`` float64.

        ``rule="task"``: each task's own recent episodes, NaN for a task with none yet.
        ``rule="pooled"``: every entry is the mean over all tasks' recent episodes (0 before any
        episode has finished, as OmniSafe's first epoch sees Jc = 0).
        """
        if rule == "pooled":
            pooled = (np.mean([e.cost - e.threshold for e in self.episodes])
                      if self.episodes else 0.0)
            return np.full(len(task_ids), pooled, np.float64)
        if rule != "task":
            raise ValueError(f"constraint rule {rule!r}: expected task or pooled")
        out = np.full(len(task_ids), np.nan, np.float64)
        for i, task_id in enumerate(task_ids):
            if self.by_task.get(task_id):
                out[i] = np.mean([e.cost - e.threshold for e in self.by_task[task_id]])
        return out

    def summary(self) -> dict[str, float]:
        """Means over the window, for the progress bar and the logs (NaN when empty)."""
        if not self.episodes:
            nan = float("nan")
            return {"ep_return": nan, "ep_cost": nan, "threshold": nan, "violation_rate": nan,
                    "ep_length": nan}
        eps = list(self.episodes)
        return {
            "ep_return": float(np.mean([e.ret for e in eps])),
            "ep_cost": float(np.mean([e.cost for e in eps])),
            "threshold": float(np.mean([e.threshold for e in eps])),
            "violation_rate": float(np.mean([e.violated for e in eps])),
            "ep_length": float(np.mean([e.length for e in eps])),
        }

    def state(self) -> dict[str, object]:
        return {"all": [asdict(e) for e in self.episodes],
                "by_task": {k: [asdict(e) for e in v] for k, v in self.by_task.items()}}

    def load_state(self, state: dict[str, object]) -> None:
        if not isinstance(state, dict) or set(state) != {"all", "by_task"}:
            raise ValueError("recent episodes: expected the per-task state of this version "
                             "(a checkpoint from before per-task constraints cannot resume)")
        self.episodes.clear()
        self.episodes.extend(EpisodeStats(**row) for row in state["all"])  # type: ignore[arg-type]
        self.by_task = {
            task: deque((EpisodeStats(**row) for row in rows), maxlen=self.task_window)
            for task, rows in state["by_task"].items()  # type: ignore[union-attr]
        }
