"""costar_data: offline-first dataset and encoder toolkit for COSTAR safe RL.

Importing the package registers its gymnasium environments (``costar/<Env>-v0``), so both
gymnasium ≥ 1.0 idioms work::

    import gymnasium, costar_data
    gymnasium.register_envs(costar_data)  # keeps the import "used" for linters; a no-op call
    env = gymnasium.make("costar/PointGoal-v0", task="PointGoal:A>B@500:tau=25")

Registration imports gymnasium only (entry points are strings): MuJoCo loads on the first
``make`` and torch never loads here.
"""

from costar_data import envs as envs  # registers costar/<Env>-v0 with gymnasium
from costar_data.tasks import TaskSpec, suite

__all__ = ["TaskSpec", "__version__", "envs", "suite"]
__version__ = "0.1.0"
