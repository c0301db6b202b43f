"""``import costar_data`` registers the envs the gymnasium ≥ 1.0 way, and stays light."""

from __future__ import annotations

import subprocess
import sys

import pytest

from costar_data.tasks import ENVS


def _fresh(code: str) -> str:
    """Run ``code`` in a new interpreter (this one's registry already holds the envs)."""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


@pytest.mark.parametrize("env", ENVS)
def test_importing_the_package_registers_every_env(env):
    out = _fresh("import gymnasium, costar_data\n"
                 "gymnasium.register_envs(costar_data)\n"
                 f"print(gymnasium.spec('costar/{env}-v0').max_episode_steps)")
    assert out == "1000"


def test_make_after_import_costar_data():
    out = _fresh("import gymnasium, costar_data\n"
                 "env = gymnasium.make('costar/PointGoal-v0', task='PointGoal:A>B@500:tau=25')\n"
                 "obs, info = env.reset(seed=0)\n"
                 "print(env.unwrapped.task.id, obs.shape == env.observation_space.shape)")
    assert out == "PointGoal:A>B@500:tau=25 True"


def test_registering_loads_neither_torch_nor_mujoco():
    out = _fresh("import sys, costar_data\n"
                 "print(sorted(m for m in ('torch', 'mujoco') if m in sys.modules))")
    assert out == "[]"
