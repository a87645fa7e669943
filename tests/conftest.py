"""Shared fixtures: envs are expensive to build and compile (MuJoCo Warp kernels + XLA), so each
task's small test env is built once per session and shared by every test file."""

from __future__ import annotations

import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import pytest  # noqa: E402

TEST_IMAGE_SIZE = 48
TEST_WORLDS = 2

_ENVS: dict = {}


def get_test_env(task: str):
    """The session's shared 2-world, 48 x 48 env of `task` (with touch), with its compiled
    batch_reset_to / batch_step. Build lazily so that a test file only pays for what it uses."""
    if task not in _ENVS:
        from rgbs_jax.sim import make_env

        _ENVS[task] = make_env(task, num_worlds=TEST_WORLDS, image_size=TEST_IMAGE_SIZE)
    return _ENVS[task]


@pytest.fixture(scope="session")
def env_factory():
    return get_test_env


@pytest.fixture(scope="session")
def pick_env():
    return get_test_env("pick_place")


@pytest.fixture(scope="session")
def rng():
    return jax.random.PRNGKey(0)
