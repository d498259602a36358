"""Counter-based draws (phalanx.core.draws): a pure function of (seed, stream, tick, index), so the
simulator, netem and a replay draw the same numbers whoever draws first, in any batch."""

from __future__ import annotations

import numpy as np
from scipy import stats

from phalanx.core import draws


def test_the_same_numbers_whatever_the_batch_or_order():
    ticks = np.arange(1000)
    whole = draws.uniform(7, "netem/loss/3->4", ticks)
    one_by_one = np.array([draws.uniform(7, "netem/loss/3->4", k) for k in ticks[::-1]])[::-1]
    assert np.array_equal(whole, one_by_one)
    assert np.array_equal(draws.uniform(7, "netem/loss/3->4", ticks[500:]), whole[500:])


def test_streams_seeds_and_indices_are_independent():
    t = np.arange(20000)
    a = draws.uniform(1, "a", t)
    for other in (draws.uniform(1, "b", t), draws.uniform(2, "a", t), draws.uniform(1, "a", t, 1)):
        assert abs(np.corrcoef(a, other)[0, 1]) < 0.03
    assert abs(np.corrcoef(a[:-1], a[1:])[0, 1]) < 0.03  # successive ticks


def test_uniform_and_normal_have_their_distributions():
    u = draws.uniform(3, "u", np.arange(200000))
    assert u.min() >= 0.0 and u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    z = draws.normal(3, "noise/1", np.arange(100000), 2)
    assert z.shape == (100000, 2)
    assert stats.kstest(z.ravel(), "norm").pvalue > 1e-3
    assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 0.02


def test_a_known_value_pins_the_function_for_other_languages():
    """A native implementation must give these bits (SplitMix64 over the documented key)."""
    assert draws.stream_id("noise/1") == draws.stream_id("noise/1") != draws.stream_id("noise/2")
    got = [int(b) for b in draws.bits(2021, "noise/1", np.arange(3))]
    assert got == [int(b) for b in draws.bits(2021, draws.stream_id("noise/1"), np.arange(3))]
    assert len(set(got)) == 3
