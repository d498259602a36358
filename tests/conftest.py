"""Shared fixtures: the shipped presets and their designs (computed once per session)."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.core.design import design
from phalanx.core.scenario import load_scenario

# The paper's Section V parameters (a, b, c, d, e) of agents 1..6, typed in from the paper.
PAPER_PARAMS = [
    (-1, 1, 0, 1, 1),
    (-1.5, 2, 0, 1, 1),
    (-2, 3, 0, 1, 1),
    (2.5, 4, 4, 1, 1),
    (3, 5, 5, 1, 1),
    (3.5, 6, 6, 1, 1),
]


@pytest.fixture(scope="session")
def case1():
    return load_scenario("paper-case1")


@pytest.fixture(scope="session")
def case1_design(case1):
    return design(case1)


@pytest.fixture(scope="session")
def case2_design():
    return design(load_scenario("paper-case2"))


@pytest.fixture(scope="session")
def stable_design():
    return design(load_scenario("stable-agents"))


def paper_plant(i: int):
    """The paper's agent i, built from its parameters (independently of the presets)."""
    a, b, c, d, e = PAPER_PARAMS[i - 1]
    if i <= 3:
        return np.array([[1, 1], [0, a]], float), np.array([[0], [b]], float), np.array([[d, 0], [0, e]], float)
    A = np.array([[1, 1, 0], [0, -1, 1], [0, a, c]], float)
    return A, np.array([[0], [0], [b]], float), np.array([[d, 0, 0], [0, e, 0]], float)


@pytest.fixture
def cpu_hog():
    """A busy loop pinned to one core for the test's duration: a slow day on demand."""
    import subprocess
    import sys

    cmd = [
        sys.executable,
        "-c",
        "import os; os.sched_setaffinity(0, {0}) if hasattr(os, 'sched_setaffinity') else None\nwhile True: pass",
    ]
    p = subprocess.Popen(cmd)
    try:
        yield p
    finally:
        p.kill()
        p.wait()
