"""The numba thread policy shared by the EDEM, debris and dust cores and their nodes."""
import os

import numba
import pytest

from destruction_sim.core import threads
from destruction_sim.core.edem.sim import EdemSim


def test_auto_threads_policy(monkeypatch):
    top = numba.config.NUMBA_NUM_THREADS
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert threads.auto_threads(0) == 1                      # small machine: one thread
    monkeypatch.setattr(os, "cpu_count", lambda: threads.AUTO_MIN_CORES)
    assert threads.auto_threads(0) == top                    # enough cores: all of numba's
    assert threads.auto_threads(1) == 1
    assert threads.auto_threads(10 ** 6) == top              # capped
    with pytest.raises(ValueError, match="threads must be >= 0"):
        threads.auto_threads(-1)
    assert EdemSim(threads=0).threads == top
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert EdemSim(threads=0).threads == 1
