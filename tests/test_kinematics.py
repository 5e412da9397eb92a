"""The derivation rule: no finite difference crosses the current step; lone observations; records."""

from __future__ import annotations

import numpy as np
import pytest

from rmpdata import kinematics
from rmpdata.kinematics import Rederive
from rmpdata.masking.config import ConfigError, Pipeline


def _track(num_steps: int = 6, current: int = 2):
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.42, 0.5])[:num_steps]
    x = np.array([0.0, 1.0, 3.0, 7.0, 15.0, 31.0])[:num_steps]
    y = np.zeros(num_steps)
    step = np.arange(num_steps)
    return x, y, t, step, kinematics.segment_starts(step, current)


def test_history_is_backward_at_the_current_step_and_the_future_starts_its_own_run() -> None:
    x, y, t, _, start = _track()
    vx, vy, heading = kinematics.derive_kinematics(x, y, t, np.ones(6, bool), start)
    assert vx[1] == pytest.approx((3.0 - 0.0) / 0.25)  # central inside the history
    assert vx[2] == pytest.approx((3.0 - 1.0) / 0.15)  # backward at the current step, not (7 - 1) / 0.2
    assert vx[3] == pytest.approx(
        (15.0 - 7.0) / 0.12
    )  # forward at the first future step, not (15 - 3) / 0.17
    assert vx[5] == pytest.approx((31.0 - 15.0) / 0.08)
    np.testing.assert_array_equal(vy, 0.0)
    np.testing.assert_array_equal(heading, 0.0)


def test_changing_the_future_leaves_the_history_bit_identical() -> None:
    x, y, t, _, start = _track()
    valid = np.ones(6, bool)
    before = kinematics.derive_kinematics(x, y, t, valid, start)
    moved = x.copy()
    moved[3:] += np.array([5.0, -2.0, 11.0])
    after = kinematics.derive_kinematics(moved, y + np.r_[0, 0, 0, 3.0, 1.0, 2.0], t, valid, start)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a[:3], b[:3])
        assert not np.array_equal(a[3:], b[3:])  # the future did change


def test_a_lone_observation_has_no_velocity_and_heading_zero() -> None:
    x, y, t, _, start = _track()
    valid = np.array([True, False, True, True, False, False])  # step 2 alone in the history
    vx, vy, heading = kinematics.derive_kinematics(x, y + 1.0, t, valid, start)
    assert np.isnan(vx[0]) and np.isnan(vx[2]) and np.isnan(vx[3]) and np.isnan(vy[2])
    assert heading[0] == 0.0 and heading[2] == 0.0 and heading[3] == 0.0
    assert np.isnan(heading[1]) and np.isnan(vx[1])


def test_slow_history_does_not_take_a_future_heading() -> None:
    t = np.arange(6) * 0.1
    x = np.array([0.0, 0.001, 0.002, 1.0, 2.0, 3.0])  # still in the history, fast north-east after it
    y = np.array([0.0, 0.0, 0.0, 1.0, 2.0, 3.0])
    start = kinematics.segment_starts(np.arange(6), 2)
    _, _, heading = kinematics.derive_kinematics(x, y, t, np.ones(6, bool), start, heading_min_speed=0.5)
    np.testing.assert_allclose(heading[:3], 0.0)  # its own net displacement (east), not pi / 4
    np.testing.assert_allclose(heading[3:], np.pi / 4)


def test_derived_headings_stay_in_the_half_open_range() -> None:
    values, valid = kinematics.heading_values(
        np.array([np.pi - 1e-9, 0.5, np.nan]), np.array([True, True, True])
    )
    assert values[0] == np.float32(-np.pi) and valid.tolist() == [True, True, False]


def test_plans_and_records() -> None:
    av1_config = {"derived_columns": {"heading": "...", "vx": "...", "vy": "..."}, "heading_min_speed": 0.7}
    plan = kinematics.plan_rederive(av1_config, "keep")
    assert plan.columns == ("heading", "vx", "vy") and plan.heading_min_speed == 0.7
    assert not kinematics.plan_rederive({}, "keep")  # WOMD / AV2: source kinematics kept
    assert kinematics.plan_rederive({}, "rederive").columns == ("heading", "vx", "vy")
    assert Rederive.from_json(plan.to_json()) == plan
    assert Rederive.from_json(None) == Rederive()
    assert kinematics.describe({}) is None
    assert kinematics.RULE_TEXT in kinematics.describe({"config": 1, "kinematics": plan.to_json()})
    assert "older rule" in kinematics.describe(av1_config)


def test_pipeline_kinematics_option() -> None:
    spec = {"generators": [{"name": "random_steps"}]}
    assert Pipeline.from_dict(spec).kinematics == "keep"
    assert "kinematics" not in Pipeline.from_dict(spec).to_json()  # existing records unchanged
    rederive = Pipeline.from_dict({**spec, "kinematics": "rederive"})
    assert Pipeline.from_dict(rederive.to_json()) == rederive
    with pytest.raises(ConfigError, match="kinematics must be one of keep, rederive"):
        Pipeline.from_dict({**spec, "kinematics": "smooth"})
