"""Collection: behaviour policies, recipes and the collector behind ``costar-collect``."""

from costar_data.collect.collector import CollectResult, collect, collect_all
from costar_data.collect.policies import Policy, make_policy
from costar_data.collect.recipe import Recipe
from costar_data.collect.worker import run_episode

__all__ = ["CollectResult", "Policy", "Recipe", "collect", "collect_all", "make_policy",
           "run_episode"]
