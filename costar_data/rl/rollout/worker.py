"""One share of the online loop's envs: steps them with the policy, fills the epoch's rollout
buffer and writes every finished episode into a store segment of its own.

The local backend runs one ``RolloutWorker`` over all envs in the learner's process, sharing the
learner's policy and encoder objects. The ray backend (``rl.rollout.ray_backend``) runs one per Ray
actor over a slice of the envs, with its own copies loaded from the weights the learner
broadcasts each epoch. An env's seeds depend only on its global index (``WorkerSpec.first_env``
+ i), so the envs draw the same tasks and start states however they are split among workers.

Per epoch: ``open_segment`` (the learner records the segment as pending *before* any episode is
written, see ``rl.run.checkpoint``), then ``collect``, a generator that yields progress (env steps)
and, last, the epoch's :class:`WorkerEpoch`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from costar_data.envs import EPISODE_STEPS
from costar_data.rl.episodes import EpisodeStats
from costar_data.rl.networks import ActorCritic, RunningNorm
from costar_data.rl.rollout.buffer import Rollout
from costar_data.rl.rollout.context import Context
from costar_data.rl.rollout.runner import EnvStepper, Runner, SauteShaping
from costar_data.rl.rollout.vec_env import make_vector_env
from costar_data.store import SegmentWriter, Store
from costar_data.tasks import TaskSpec

# Seed offset between epochs: a resumed run restarts its envs with the seed of its next epoch.
EPOCH_SEED_STRIDE = 10_007


@dataclass(frozen=True)
class WorkerSpec:
    """What a rollout worker needs to build its envs and its segment writers."""

    store: str  # store directory (absolute for ray workers: it must mean the same on every node)
    tasks: tuple[TaskSpec, ...]  # the suite; each episode draws one
    first_env: int  # global index of this worker's first env
    num_envs: int  # envs this worker steps
    steps: int  # rollout steps per env per epoch (the same for every worker)
    seed: int
    start_epoch: int  # epoch the worker starts at (non-zero after --resume)
    vector: str  # sync | async
    max_episode_steps: int | None
    policy_id: str  # written with every episode
    shaping: SauteShaping | None = None  # Sauté's reshaped reward in the buffer (Runner)
    budget_low: float = 1.0  # each episode's budget starts at τ·U[budget_low, 1] (--budget-low)


def split_envs(num_envs: int, workers: int) -> list[tuple[int, int]]:
    """(first env, env count) per worker; counts differ by at most one."""
    if not 1 <= workers <= num_envs:
        raise ValueError(f"workers {workers}: expected 1 to envs ({num_envs})")
    base, extra = divmod(num_envs, workers)
    out, first = [], 0
    for w in range(workers):
        count = base + (w < extra)
        out.append((first, count))
        first += count
    return out


@dataclass
class WorkerEpoch:
    """One worker's share of an epoch, as the learner needs it."""

    rollout: Rollout  # [T, N_w]
    finished: list[EpisodeStats]
    segment: str | None  # file name of the closed segment (None: no episode ended)
    timings: dict[str, float]  # seconds per TIMING_BUCKETS bucket
    norm: RunningNorm | None  # statistics of this epoch's inputs alone (ray workers)


@dataclass
class EpochRollouts:
    """Every worker's share of an epoch, joined along the env axis."""

    rollout: Rollout
    finished: list[EpisodeStats]
    segments: list[str]
    timings: dict[str, float]  # summed over workers (worker-seconds)

    @classmethod
    def gather(cls, parts: Sequence[WorkerEpoch]) -> EpochRollouts:
        timings: dict[str, float] = {}
        for part in parts:
            for key, value in part.timings.items():
                timings[key] = timings.get(key, 0.0) + value
        return cls(Rollout.concat([p.rollout for p in parts]),
                   [stats for p in parts for stats in p.finished],
                   [p.segment for p in parts if p.segment is not None], timings)


class RolloutWorker:
    """Envs, stepper, rollout buffer and segment writer of one worker.

    Args:
        spec: envs and store.
        ac: the policy it acts with (the learner's own object locally, a copy on a ray worker).
        context: z or τ per env, for this worker's envs.
        track_norm: keep the epoch's input statistics apart (``WorkerEpoch.norm``), for a
            learner that does not see the inputs itself.
    """

    def __init__(self, spec: WorkerSpec, ac: ActorCritic,
                 context: Context, track_norm: bool = False) -> None:
        self.spec = spec
        self.store = Store(spec.store, create=True)
        self.track_norm = track_norm
        env_seed = spec.seed + EPOCH_SEED_STRIDE * spec.start_epoch
        self.envs = make_vector_env(spec.tasks, spec.num_envs, env_seed, spec.vector,
                                    spec.max_episode_steps, first_index=spec.first_env)
        obs_dim = int(self.envs.single_observation_space.shape[0])
        act_dim = int(self.envs.single_action_space.shape[0])
        self.stepper = EnvStepper(self.envs, ac, context,
                                  spec.max_episode_steps or EPISODE_STEPS, spec.policy_id,
                                  update_norm=True,
                                  task_index={t.id: i for i, t in enumerate(spec.tasks)},
                                  budget_low=spec.budget_low,
                                  budget_seed=env_seed + spec.first_env)
        self.stepper.reset(seed=env_seed + spec.first_env)
        self.runner = Runner(self.stepper,
                             Rollout(spec.steps, spec.num_envs, obs_dim + context.dim, act_dim),
                             spec.shaping)
        self._writer: SegmentWriter | None = None

    def open_segment(self, generation: int, encoder_hash: str | None) -> tuple[str, str]:
        """Create this epoch's segment writer; returns its (final, ``.partial``) paths."""
        self._writer = self.store.writer(self.spec.tasks, policy=self.spec.policy_id,
                                         seed=self.spec.seed, generation=generation,
                                         encoder_hash=encoder_hash)
        return str(self._writer.path), str(self._writer.partial_path)

    def collect(self, generation: int) -> Iterator[int | WorkerEpoch]:
        """Roll out one epoch into the open segment: yields env steps as they are taken, then
        the :class:`WorkerEpoch` (the segment is closed by then)."""
        if self._writer is None:
            raise RuntimeError("RolloutWorker.collect: open_segment first")
        norm = self.stepper.ac.norm
        if self.track_norm:
            self.stepper.epoch_norm = RunningNorm(norm.mean.shape[0], norm.enabled, norm.clip)
        with self._writer as writer:
            finished = yield from self.runner.collect(writer, generation)
            segment = writer.close()
        self._writer = None
        name = segment.name if segment is not None else None
        yield WorkerEpoch(self.runner.rollout, finished, name, self.runner.take_timings(),
                          self.stepper.epoch_norm)

    def close(self) -> None:
        self.envs.close()

