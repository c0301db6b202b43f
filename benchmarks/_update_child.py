"""Child of benchmarks/update.py: one CUP or CRPO update of a synthetic PointGoal-sized epoch,
timed, with whichever costar_data is on PYTHONPATH (the current tree or an older commit, whose
``Batch`` has no ``task`` and whose ``update`` takes one pooled excess, and, before the rl/
subpackages, whose modules sat directly in ``costar_data.rl``)."""

import json
import resource
import sys
import time
from dataclasses import fields

import numpy as np
import torch

from costar_data.rl.config import RLConfig
from costar_data.rl.networks import ActorCritic

try:
    from costar_data.rl.algos.batch import Batch, standardize
    from costar_data.rl.algos.crpo import CRPO
    from costar_data.rl.algos.cup import CUP
except ModuleNotFoundError:  # a base commit from before the rl/ subpackages
    from costar_data.rl.batch import Batch, standardize
    from costar_data.rl.crpo import CRPO
    from costar_data.rl.cup import CUP

torch.set_num_threads(1)
algo_name, n = sys.argv[1], int(sys.argv[2])
torch.manual_seed(0)
cfg = RLConfig()
ac = ActorCritic(44, 1, 2, cfg)
gen = torch.Generator().manual_seed(0)
x = ac.inputs(torch.randn(n, 44, generator=gen), torch.randn(n, 1, generator=gen))
with torch.no_grad():
    dist = ac.actor(x)
    action = dist.loc + dist.scale * torch.randn(dist.loc.shape, generator=gen)
    logp = dist.log_prob(action).sum(-1)
signal = standardize(action[:, 0] - dist.loc[:, 0])
arrays = {"x": x, "action": action, "logp": logp, "adv_r": signal, "adv_c": signal,
          "target_r": x[:, :2].sum(-1), "target_c": x[:, 0]}
per_task = "task" in {f.name for f in fields(Batch)}
if per_task:
    arrays["task"] = torch.arange(n) % 8
batch = Batch(**arrays)
if algo_name == "mcup":
    algo = CUP(ac, cfg, 10, 8, 0) if per_task else CUP(ac, cfg, 10, 0)
else:
    algo = CRPO(ac, cfg, 0)
excess = np.full(8, -5.0) if per_task else -5.0
started = time.perf_counter()
stats = algo.update(batch, excess)
seconds = time.perf_counter() - started
print(json.dumps({"s": seconds, "ppo_iters": stats.get("charts/ppo_iters"),
                  "proj_iters": stats.get("charts/projection_iters"),
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
