"""Test harness shared by every test.

* ROS isolation: every test that creates ROS entities takes the ``ros_domain`` fixture
  (its own ROS_DOMAIN_ID, discovery pinned to loopback) or ``rclpy_context`` (an rclpy
  Context initialised with that domain id). Domain ids 1..99 are handed out per test.
* Network isolation: multi-process tests run their processes through ``netns_cmd`` /
  ``run_in_netns``: a fresh network namespace (``unshare --net``) with only ``lo`` up, so
  no DDS packet can reach any other address. (``./dsim test`` also runs the whole suite
  inside one such namespace.)
* Scene cache: ``DSIM_CACHE_DIR`` is a fresh directory per session (unless set).
* Hypothesis: the ``ci`` profile by default, derandomized and without the example database,
  so a commit passes or fails the same way on every run and every machine;
  ``--hypothesis-profile=explore`` runs many random examples (failures are kept in
  .hypothesis/ and replayed next time), ``--hypothesis-seed=N`` one reproducible random run.
"""
from __future__ import annotations

import itertools
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

from harness import netns_cmd, run_in_netns  # noqa: F401  (re-exported for tests)

ROOT = Path(__file__).resolve().parents[1]

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile("ci")     # pytest's --hypothesis-profile loads another one after this

_domain_ids = itertools.count(1 + (os.getpid() % 40))


def _ensure_env() -> None:
    try:
        import destruction_sim_msgs  # noqa: F401
    except ImportError:
        pytest.exit("destruction_sim_msgs is not importable: run the tests with ./dsim test "
                    "(after ./setup.sh), which sets the environment from tools/env.sh", returncode=4)


def pytest_sessionstart(session):  # noqa: D103
    # the scene cache (core/cache.py) of this session only: nothing from a user's
    # ~/.cache leaks in, and the session's own runs share it (nodes inherit the variable)
    if "DSIM_CACHE_DIR" not in os.environ:
        os.environ["DSIM_CACHE_DIR"] = tempfile.mkdtemp(prefix="dsim-test-cache-")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)


def next_domain_id() -> int:
    d = next(_domain_ids)
    return 1 + (d - 1) % 99


@pytest.fixture
def ros_domain(monkeypatch) -> int:
    """A ROS_DOMAIN_ID of this test's own, discovery on loopback, set in os.environ."""
    _ensure_env()
    d = next_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return d


@pytest.fixture
def rclpy_context(ros_domain):
    """An initialised rclpy Context on this test's domain; shut down afterwards."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def python_exe() -> str:
    return sys.executable
