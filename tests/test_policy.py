"""The realtime agent's input policy as pure logic: arrival patterns in, the inputs of tick k out.

No processes: :class:`phalanx.core.policy.InputPolicy` is the code the agent process runs, and
:func:`phalanx.core.netsim.simulate_arrivals` runs it inside the reference simulator.
"""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.core.netsim import Arrivals, simulate_arrivals
from phalanx.core.policy import InputPolicy, PolicyConfig
from phalanx.core.simulate import simulate

DT = 0.01


def policy(**kw) -> InputPolicy:
    return InputPolicy(PolicyConfig(DT, **kw), start_s=0.0)


def v(*x: float) -> np.ndarray:
    return np.array(x, float)


def test_on_time_inputs_are_used_as_they_are():
    p = policy()
    p.measured(0, v(1.0, 2.0), 0.001)
    p.delivered(0, "delivery-0", 0.002)
    assert p.complete(0)
    inp = p.inputs(0, 0.008, y_pred=v(0.5, 0.5), y_raw=v(9, 9), adversary_alive=True)
    assert inp.source == "measured" and np.array_equal(inp.yc, v(1.0, 2.0)) and inp.delivery == "delivery-0"
    assert not inp.fallback


def test_a_late_measurement_holds_its_innovation_not_the_raw_value():
    p = policy()
    p.measured(0, v(1.0, 1.0), 0.001)
    p.inputs(0, 0.008, y_pred=v(0.0, 0.0), y_raw=v(9, 9), adversary_alive=True)
    # tick 1: y^c(1) has not come; tick 2: y^c(1) came late (after tick 1's wait)
    i1 = p.inputs(1, 0.018, y_pred=v(0.2, 0.2), y_raw=v(9, 9), adversary_alive=True)
    assert i1.source == "held" and np.allclose(i1.yc, v(0.2, 0.2) + (v(1.0, 1.0) - v(0.0, 0.0)))
    p.measured(1, v(3.0, 3.0), 0.019)
    i2 = p.inputs(2, 0.028, y_pred=v(0.4, 0.4), y_raw=v(9, 9), adversary_alive=True)
    # the innovation of tick 1 (y^c(1) − ŷ(1) = 3 − 0.2), on this tick's prediction
    assert i2.source == "held" and np.allclose(i2.yc, v(0.4, 0.4) + v(2.8, 2.8))
    assert p.counters["late_measurements"] == 1 and p.counters["held_innovation_ticks"] == 2


def test_the_innovation_is_held_for_stale_ticks_then_prediction_only():
    p = policy(stale_ticks=2)
    p.measured(0, v(1.0), 0.0)
    p.inputs(0, 0.008, y_pred=v(0.0), y_raw=v(9), adversary_alive=True)
    sources = [
        p.inputs(k, k * DT + 0.008, y_pred=v(0.0), y_raw=v(9), adversary_alive=True).source for k in (1, 2, 3, 4)
    ]
    assert sources == ["held", "held", "predict", "predict"]
    assert p.counters["stale_measurement_ticks"] == 2


def test_without_holding_a_missing_measurement_is_prediction_only():
    p = policy(hold_innovation=False)
    p.measured(0, v(1.0), 0.0)
    p.inputs(0, 0.008, y_pred=v(0.0), y_raw=v(9), adversary_alive=True)
    inp = p.inputs(1, 0.018, y_pred=v(0.3), y_raw=v(9), adversary_alive=True)
    assert inp.source == "predict" and np.array_equal(inp.yc, v(0.3))


def test_an_older_measurement_after_a_newer_one_is_stale():
    p = policy()
    assert p.measured(5, v(5.0), 0.05)
    assert not p.measured(4, v(4.0), 0.051)
    assert p.counters["stale"] == 1 and p.latest_measured_tick == 5


def test_start_up_predicts_then_falls_back_to_the_raw_sensor():
    p = policy(sensor_hold_s=0.5)
    assert p.inputs(0, 0.1, y_pred=v(0.1), y_raw=v(7.0), adversary_alive=True).source == "predict"
    late = p.inputs(60, 0.6, y_pred=v(0.1), y_raw=v(7.0), adversary_alive=True)
    assert late.source == "raw" and late.fallback and np.array_equal(late.yc, v(7.0))


def test_the_adversary_gone_means_the_raw_sensor():
    p = policy()
    p.measured(0, v(1.0), 0.0)
    inp = p.inputs(0, 0.008, y_pred=v(0.0), y_raw=v(2.0), adversary_alive=False)
    assert inp.source == "raw" and np.array_equal(inp.yc, v(2.0))


def test_a_measurement_older_than_sensor_hold_means_the_raw_sensor():
    p = policy(sensor_hold_s=0.2)
    p.measured(0, v(1.0), 0.0)
    assert p.inputs(30, 0.308, y_pred=v(0.0), y_raw=v(2.0), adversary_alive=True).source == "raw"
    assert p.counters["fallback_ticks"] == 1


def test_deliveries_newest_at_or_before_the_tick_and_not_too_old():
    p = policy(net_hold_s=0.05)
    p.delivered(3, "d3", 0.031)
    p.delivered(4, "d4", 0.041)  # sent ahead: slot 4's, not for tick 3
    assert p.inputs(3, 0.038, v(0), v(0), True).delivery == "d3"
    assert p.inputs(4, 0.048, v(0), v(0), True).delivery == "d4"
    assert p.inputs(6, 0.068, v(0), v(0), True).delivery == "d4"  # held: 27 ms old
    assert p.inputs(20, 0.208, v(0), v(0), True).delivery is None  # older than net_hold
    assert p.counters["net_timeouts"] == 1
    assert not p.delivered(2, "d2", 0.21) and p.counters["stale"] == 1


def test_simulate_arrivals_without_loss_is_simulate(case1_design):
    a = simulate(case1_design, duration_s=1.0, stepper="ticks")
    b = simulate_arrivals(case1_design, duration_s=1.0)
    assert np.array_equal(a.E, b.E) and np.array_equal(a.tracking_error, b.tracking_error)
    assert b.extra["counters"]["held_innovation_ticks"] == 0 and b.extra["counters"]["measured"] == 6 * 1000


@pytest.mark.slow
def test_holding_the_innovation_survives_heavy_loss_where_prediction_only_diverges(case1_design):
    """80 % of the y^c lost (Case 1, dt = 1 ms): holding the innovation tracks the lossless run;
    predicting only on the ticks without data divides the observer's gain by five, and Case 1's
    open-loop-unstable agents diverge."""
    ref = simulate(case1_design, duration_s=8.0)
    lossy = Arrivals(lost=0.8, seed=3)
    held = simulate_arrivals(case1_design, arrivals=lossy, duration_s=8.0)
    pred = simulate_arrivals(
        case1_design, arrivals=lossy, duration_s=8.0, policy=PolicyConfig(0.001, hold_innovation=False)
    )
    assert held.extra["counters"]["held_innovation_ticks"] > 0.7 * 6 * 8000
    assert abs(held.E_at(8.0) / ref.E_at(8.0) - 1) < 0.05, (held.E_at(8.0), ref.E_at(8.0))
    assert pred.E_at(8.0) > 100 * ref.E_at(8.0), (pred.E_at(8.0), ref.E_at(8.0))


def test_phalanx_simulate_models_a_lossy_network_and_says_what_the_policy_did(tmp_path, capsys):
    from phalanx.cli.main import main

    out = tmp_path / "lossy.json"
    assert (
        main(
            [
                "simulate",
                "paper-case1",
                "--duration",
                "2",
                "--lost",
                "0.5",
                "--net-late",
                "0.3",
                "--seed",
                "1",
                "--json",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "innovation held" in err and "predict-only" in err
    import json

    j = json.loads(out.read_text())
    assert j["E"][0] is not None and all(v is not None and v < 100 for v in j["E"])
    assert main(["simulate", "paper-case1", "--lost", "1.5", "--quiet"]) == 2
    assert "lost must be a probability in [0, 1], got 1.5" in capsys.readouterr().err
