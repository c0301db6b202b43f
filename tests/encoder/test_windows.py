import numpy as np
import pytest
import torch

from costar_data.encoder.errors import EncoderDataError
from costar_data.encoder.features import Normaliser, token_dim
from costar_data.encoder.windows import WindowSampler, recent_steps
from costar_data.tasks import TaskSpec

K = 32
STEPS = 200  # per synthetic episode


def _sampler(tasks: list[TaskSpec], arrays: list[dict], **kwargs: object) -> WindowSampler:
    kwargs.setdefault("normaliser", Normaliser.identity(token_dim(6, 2)))
    kwargs.setdefault("tokens", "paper")  # synthetic obs of 6: no env's layout, the raw token
    return WindowSampler([t.id for t in tasks], arrays, K, **kwargs)


def _codes(tokens: torch.Tensor) -> np.ndarray:
    """Row codes (task · 1e6 + episode · 1e3 + t) that the synthetic arrays put in obs[0]."""
    return tokens[..., 0].numpy().astype(np.int64)


def test_windows_are_consecutive_steps_of_one_episode_left_padded(
    train_tasks: list[TaskSpec], arrays: list[dict]
) -> None:
    sampler = _sampler(train_tasks, arrays)
    batch = sampler.sample_windows("train", 500)
    codes, mask = _codes(batch.tokens), batch.mask.numpy()
    for w in range(codes.shape[0]):
        valid = codes[w][mask[w]]
        assert mask[w][-1] and np.all(np.diff(mask[w].astype(int)) >= 0)  # padding only on the left
        assert np.all(np.diff(valid) == 1)  # consecutive steps, never across episodes
        assert valid[0] // 10**6 == int(batch.task[w])
        assert valid[-1] % 1000 == int(batch.t_last[w]) and valid[0] % 1000 == int(batch.t_first[w])
        assert (mask[w].sum() == K) == (int(batch.t_last[w]) >= K - 1)
    assert (batch.tokens[~batch.mask] == 0).all()
    # Windows end anywhere in an episode: at its start (padded) and at its very end.
    assert int(batch.t_last.min()) < K - 1 and int(batch.t_last.max()) == STEPS - 1


def test_episode_split_keeps_heldout_windows_disjoint(
    train_tasks: list[TaskSpec], make_arrays
) -> None:
    arrays = make_arrays(train_tasks, episodes=4)
    sampler = _sampler(train_tasks, arrays, heldout_fraction=0.25)
    assert sampler.episodes("train") == 12 and sampler.episodes("heldout") == 4
    assert sampler.steps("train") + sampler.steps("heldout") == 16 * STEPS
    episodes = {}
    for split in ("train", "heldout"):
        batch = sampler.sample_windows(split, 400)
        codes = _codes(batch.tokens)[batch.mask.numpy()]
        episodes[split] = set((codes // 1000).tolist())
    assert not episodes["train"] & episodes["heldout"]
    per_task = {code // 1000 for code in episodes["heldout"]}
    assert len(per_task) == len(train_tasks)  # one held-out episode per task


def test_pairs_hold_distinct_tasks_and_matching_positives(
    train_tasks: list[TaskSpec], arrays: list[dict]
) -> None:
    sampler = _sampler(train_tasks, arrays)
    pairs = sampler.sample_pairs(groups=50, n_tasks=3)
    assert pairs.anchor.tokens.shape == (50, 3, K, token_dim(6, 2))
    assert torch.equal(pairs.anchor.task, pairs.positive.task)
    assert all(len(set(row.tolist())) == 3 for row in pairs.anchor.task)
    assert set(pairs.anchor.task.unique().tolist()) == set(range(len(train_tasks)))
    assert (_codes(pairs.positive.tokens)[:, :, -1] // 10**6 == pairs.positive.task.numpy()).all()


def test_row_order_does_not_matter_and_draws_are_seeded(
    train_tasks: list[TaskSpec], arrays: list[dict]
) -> None:
    order = np.random.default_rng(0).permutation(len(arrays[0]["t"]))
    shuffled = [{k: v[order] for k, v in a.items()} for a in arrays]
    one = _sampler(train_tasks, arrays, seed=5).sample_pairs(4, 4)
    two = _sampler(train_tasks, shuffled, seed=5).sample_pairs(4, 4)
    assert torch.equal(one.anchor.tokens, two.anchor.tokens)
    other = _sampler(train_tasks, arrays, seed=6).sample_pairs(4, 4)
    assert not torch.equal(one.anchor.tokens, other.anchor.tokens)


def test_pairs_among_some_labels_draw_only_those_and_all_of_them_draw_the_default(
    train_tasks: list[TaskSpec], arrays: list[dict]
) -> None:
    default = _sampler(train_tasks, arrays, seed=5).sample_pairs(4, 4)
    every = _sampler(train_tasks, arrays, seed=5)
    same = every.sample_pairs(4, 4, among=torch.arange(every.n_labels))
    assert torch.equal(default.anchor.tokens, same.anchor.tokens)
    assert torch.equal(default.positive.tokens, same.positive.tokens)
    some = every.sample_pairs(20, 2, among=torch.tensor([1, 3]))
    assert set(some.anchor.label.unique().tolist()) == {1, 3}
    with pytest.raises(EncoderDataError, match=r"expected 2\.\.2 "):
        every.sample_pairs(2, 3, among=torch.tensor([1, 3]))


def test_fitted_normaliser_uses_training_rows(
    train_tasks: list[TaskSpec], arrays: list[dict]
) -> None:
    sampler = _sampler(train_tasks, arrays, normaliser=None)
    batch = sampler.sample_windows("train", 300)
    real = batch.tokens[batch.mask]
    assert real[:, 1:].mean(0).abs().max() < 0.2  # obs[0] is a row code, skip it
    assert (real[:, 1:].std(0) - 1).abs().max() < 0.2
    tau = sampler.normaliser.mean[-1]
    assert tau == pytest.approx(np.mean([t.threshold for t in train_tasks]), rel=1e-3)


def test_bad_data_raises_one_line_errors(train_tasks: list[TaskSpec], make_arrays) -> None:
    arrays = make_arrays(train_tasks)
    gap = [dict(a) for a in arrays]
    gap[1] = {k: np.delete(v, 50, axis=0) for k, v in gap[1].items()}
    with pytest.raises(EncoderDataError, match=r"task \S+: episode 10 jumps from step 49 to 51"):
        _sampler(train_tasks, gap)
    missing = [dict(a) for a in arrays]
    del missing[2]["cost"]
    with pytest.raises(EncoderDataError, match="missing field"):
        _sampler(train_tasks, missing)
    wide = [dict(a) for a in arrays]
    wide[3]["obs"] = np.zeros((len(wide[3]["t"]), 7), np.float32)
    with pytest.raises(EncoderDataError, match="field 'obs' has last dim 7, expected 6"):
        _sampler(train_tasks, wide)
    with pytest.raises(EncoderDataError, match="at least 2 are needed"):
        _sampler(train_tasks, make_arrays(train_tasks, episodes=1))
    with pytest.raises(EncoderDataError, match=r"batch_tasks = 5: expected 2\.\.4"):
        _sampler(train_tasks, arrays).sample_pairs(2, 5)
    no_heldout = _sampler(train_tasks, arrays, heldout_fraction=0.0)
    with pytest.raises(EncoderDataError, match="no heldout transitions"):
        no_heldout.sample_windows("heldout", 1)


def _all_windows(sampler: WindowSampler, split: str = "train") -> dict[str, set[tuple]]:
    """Per task id, every window the split can draw, as tuples of row codes."""
    pool = sampler._pool_of(split)
    out = {}
    for i, task_id in enumerate(sampler.task_ids):
        start = int(pool.offset[i])
        batch = sampler._gather(pool.ends[start:start + int(pool.count[i])])
        codes, mask = _codes(batch.tokens), batch.mask.numpy()
        out[task_id] = {tuple(c[m]) for c, m in zip(codes, mask, strict=True)}
    return out


def test_extend_matches_building_from_all_rows(train_tasks: list[TaskSpec], make_arrays) -> None:
    first = make_arrays(train_tasks[:2], episodes=2)
    later = make_arrays(train_tasks[1:], episodes=3, seed=1)  # task 1 grows; 2, 3 are new
    grown = _sampler(train_tasks[:2], first, heldout_fraction=0.0)  # as finetuning builds it
    for _ in range(2):  # the second extend makes the token buffer grow past its first doubling
        grown.extend([t.id for t in train_tasks[1:]], later)

    batches = [(train_tasks[:2], first), (train_tasks[1:], later), (train_tasks[1:], later)]
    merged = []
    for task in train_tasks:  # each task's rows of every batch, episode ids kept distinct
        parts = [dict(a, episode=a["episode"] + 1000 * n)
                 for n, (tasks, arrays) in enumerate(batches)
                 for t, a in zip(tasks, arrays, strict=True) if t == task]
        merged.append({k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
    whole = _sampler(train_tasks, merged, heldout_fraction=0.0)

    assert grown.task_ids == whole.task_ids == [t.id for t in train_tasks]
    assert grown.steps("train") == whole.steps("train") == (2 * 2 + 2 * 3 * 3) * STEPS
    assert grown.episodes("train") == whole.episodes("train") == 4 + 18
    assert _all_windows(grown) == _all_windows(whole)
    pairs = grown.sample_pairs(8, 4)  # every problem spans old and new tasks
    assert set(pairs.anchor.task.flatten().tolist()) == set(range(4))


def _multi_sampler(multi_store, labels: str, k: int = 32) -> tuple[list, WindowSampler]:
    from costar_data.encoder.data import load_tasks, open_store

    tasks, arrays = load_tasks(open_store(multi_store))
    return tasks, WindowSampler([t.id for t in tasks], arrays, k, 0.25, seed=0, labels=labels)


def test_constraint_labels_skip_straddling_windows_and_pair_across_episodes(multi_store) -> None:
    # Real store: 8 multi-suite tasks (A, B, A>B@500, B>A@500 × τ 20, 25), 2 episodes each, so
    # every label's training windows come from several episodes of several tasks.
    tasks, sampler = _multi_sampler(multi_store, "constraint")
    assert sorted(sampler.label_ids) == sorted(
        f"PointGoal:{layout}:tau={tau}" for layout in "AB" for tau in (20, 25))
    pairs = sampler.sample_pairs(200, 4)
    for batch in (pairs.anchor, pairs.positive):
        task, label = batch.task.numpy(), batch.label.numpy()
        t_first, t_last = batch.t_first.numpy(), batch.t_last.numpy()
        for i in np.ndindex(task.shape):
            spec = tasks[task[i]]
            active = spec.constraint_at(int(t_last[i])).id
            assert sampler.label_ids[label[i]] == active  # the constraint at the window's end
            assert spec.constraint_at(int(t_first[i])).id == active  # and over all of it
    assert torch.equal(pairs.anchor.label, pairs.positive.label)
    assert not (pairs.anchor.episode == pairs.positive.episode).any()  # never the same episode
    # A label's windows come from every task whose cost function it is at some time: A and
    # A>B@500 before step 500 are positives of each other, not negatives.
    crossed = pairs.anchor.task != pairs.positive.task
    assert crossed.float().mean() > 0.3


def test_recent_labels_draw_windows_past_a_switch_by_their_last_steps(multi_store) -> None:
    k = 32
    tasks, sampler = _multi_sampler(multi_store, "recent", k)
    recent = recent_steps(k)
    pairs = sampler.sample_pairs(400, 4)
    crossing = 0
    for batch in (pairs.anchor, pairs.positive):
        task, label, t_last = batch.task.numpy(), batch.label.numpy(), batch.t_last.numpy()
        for i in np.ndindex(task.shape):
            spec, end = tasks[task[i]], int(t_last[i])
            active = spec.constraint_at(end).id
            assert sampler.label_ids[label[i]] == active
            assert spec.constraint_at(max(end - recent + 1, 0)).id == active  # last k/4 steps
            crossing += spec.constraint_at(max(end - k + 1, 0)).id != active
    assert crossing > 0  # windows that began under the old constraint are drawn, by the new one
    assert not (pairs.anchor.episode == pairs.positive.episode).any()


def test_recent_cost_labels_join_the_thresholds_of_one_cost_function(multi_store) -> None:
    # The multi suite's τ 20 and 25 of each layout are one label: an encoder that does not see
    # τ (invariant-notau) is asked for the cost function alone.
    k = 32
    tasks, sampler = _multi_sampler(multi_store, "recent-cost", k)
    assert sorted(sampler.label_ids) == ["PointGoal:A", "PointGoal:B"]
    pairs = sampler.sample_pairs(400, 2)
    taus = set()
    for batch in (pairs.anchor, pairs.positive):
        for task, label, end in zip(batch.task.numpy().ravel(), batch.label.numpy().ravel(),
                                    batch.t_last.numpy().ravel(), strict=True):
            active = tasks[task].constraint_at(int(end))
            assert sampler.label_ids[label] == f"PointGoal:{active.schedule}"
            taus.add(tasks[task].threshold)
    assert taus == {20.0, 25.0}
    assert (pairs.anchor.task != pairs.positive.task).any()  # positives across τ


def test_task_labels_keep_the_papers_pairs(multi_store) -> None:
    tasks, sampler = _multi_sampler(multi_store, "task")
    assert sampler.label_ids == [t.id for t in tasks]
    pairs = sampler.sample_pairs(400, 8)
    assert torch.equal(pairs.anchor.task, pairs.positive.task)
    straddles = (pairs.anchor.t_first < 500) & (pairs.anchor.t_last >= 500)
    assert straddles.any()  # the paper's labels draw windows across the switch
    assert (pairs.anchor.episode == pairs.positive.episode).any()  # and same-episode positives


def test_constraint_labels_need_two_episodes_per_label(train_tasks: list[TaskSpec],
                                                       make_arrays) -> None:
    arrays = make_arrays(train_tasks, episodes=2)  # one training episode per task (and label)
    sampler = _sampler(train_tasks, arrays, labels="constraint")
    with pytest.raises(EncoderDataError, match="train windows of one episode only"):
        sampler.sample_pairs(2, 4)
    paper = _sampler(train_tasks, arrays, labels="task")
    assert paper.sample_pairs(2, 4).anchor.tokens.shape[:2] == (2, 4)
