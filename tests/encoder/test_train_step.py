"""contrastive_step and evaluate on synthetic arrays (the real-store runs are in test_pretrain)."""

import numpy as np
import torch

from costar_data.encoder import EncoderConfig, EvalSet, SafeTaskEncoder, contrastive_step, evaluate
from costar_data.encoder.windows import WindowSampler
from costar_data.tasks import TaskSpec


def test_steps_lower_the_loss_and_identify_heldout_tasks(
    train_tasks: list[TaskSpec], make_arrays
) -> None:
    arrays = make_arrays(train_tasks, episodes=4, steps=150)
    for index, a in enumerate(arrays):
        # One τ and one cost rate for all: only *which* states cost tells the tasks apart, the
        # way COSTAR's tasks differ by cost function.
        a["threshold"][:] = 25.0
        column, sign = 1 + index // 2, (1, -1)[index % 2]
        a["cost"] = (sign * a["obs"][:, column] > 0.5).astype(np.float32)
    sampler = WindowSampler([t.id for t in train_tasks], arrays, 16, 0.25, seed=0, tokens="paper")
    torch.manual_seed(0)
    config = EncoderConfig(window=16, width=32, ff_width=64, residual_hidden=32, z_dim=8,
                           tokens="paper")
    model = SafeTaskEncoder(config, sampler.obs_dim, sampler.act_dim, sampler.normaliser)
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    eval_set = EvalSet.draw(sampler, train_tasks, prototypes=16, queries=16, seed=0)
    before = evaluate(model, eval_set)
    losses = [contrastive_step(model, optimizer, sampler.sample_pairs(8, 4)).loss
              for _ in range(40)]
    after = evaluate(model, eval_set)
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:5])
    assert after.accuracy >= 0.9 and after.loss < 0.5 * before.loss
    assert after.mi_bound > 0.6 * after.log_n
    assert after.ambiguous == 0 and after.accuracy_unambiguous == after.accuracy
    assert after.z.shape == (4 * 16, 8) and np.isfinite(after.z).all()
