"""ActorCritic's critics without z (``--no-critic-z``): they read the observation and the
context's last columns (τ or the budget) and nothing of z, the actor reads everything."""

from __future__ import annotations

import pytest
import torch

from costar_data.rl.config import RLConfig
from costar_data.rl.networks import ActorCritic

OBS, Z, ACT = 5, 4, 2


def test_critics_without_z_ignore_its_columns_and_read_the_budget():
    torch.manual_seed(0)
    ac = ActorCritic(OBS, Z + 1, ACT, RLConfig(hidden_sizes=(16,)), critic_skip=Z)
    assert ac.cost_critic.net[0].in_features == OBS + 1
    x = torch.randn(32, OBS + Z + 1)
    other_z = x.clone()
    other_z[:, OBS:OBS + Z] = torch.randn(32, Z)
    other_budget = x.clone()
    other_budget[:, -1] += 1.0
    for critic in (ac.reward_critic, ac.cost_critic):
        torch.testing.assert_close(critic(other_z), critic(x))
        assert not torch.allclose(critic(other_budget), critic(x))
    assert not torch.allclose(ac.actor(other_z).loc, ac.actor(x).loc)  # the actor reads z

    rebuilt = ActorCritic.from_dims(ac.dims, RLConfig(hidden_sizes=(16,)))
    rebuilt.load_state_dict(ac.state_dict())
    torch.testing.assert_close(rebuilt.cost_critic(other_z), ac.cost_critic(x))
    # a checkpoint from before critic_skip has no such size: critics read everything
    old = ActorCritic.from_dims({"obs": OBS, "context": Z + 1, "act": ACT}, RLConfig())
    assert old.critic_skip == 0 and old.cost_critic.net[0].in_features == OBS + Z + 1
    with pytest.raises(ValueError, match="critic_skip 7: expected 0 to the context's 5"):
        ActorCritic(OBS, Z + 1, ACT, RLConfig(), critic_skip=7)
