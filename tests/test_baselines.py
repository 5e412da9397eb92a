import numpy as np
import pyarrow as pa

from rmpdata.baselines import ConstantTurnRateModes, _predict_part
from rmpdata.metrics.predictions import as_prediction_set

NUM_STEPS, CURRENT = 12, 7


def _one_track(vx: list[float | None], valid: list[bool]) -> tuple[pa.Table, pa.Table]:
    stamps = [0.1 * step for step in range(NUM_STEPS)]
    scenarios = pa.table(
        {
            "scenario_id": ["s"],
            "num_steps": [NUM_STEPS],
            "current_step": [CURRENT],
            "timestamps_s": [stamps],
        }
    )
    x = [2.0 * t for t in stamps]  # 2 m/s along +x
    agents = pa.table(
        {
            "scenario_id": ["s"] * NUM_STEPS,
            "track_id": ["a"] * NUM_STEPS,
            "step": list(range(NUM_STEPS)),
            "valid": valid,
            "x": x,
            "y": [0.0] * NUM_STEPS,
            "vx": pa.array(vx, pa.float32()),
            "vy": pa.array([None if v is None else 0.0 for v in vx], pa.float32()),
            "heading": pa.array([0.0] * NUM_STEPS, pa.float32()),
            "is_target": [True] * NUM_STEPS,
        }
    )
    return scenarios, agents


def _mode0_endpoint(scenarios: pa.Table, agents: pa.Table) -> np.ndarray:
    """Mode 0 (constant velocity) at the last future step, m, shape (2,)."""
    (table,) = _predict_part(scenarios, agents, NUM_STEPS, 1, "is_target", ConstantTurnRateModes())
    return as_prediction_set(table).xy[0, 0, -1]


def test_a_null_last_velocity_falls_back_to_the_last_two_observed_positions():
    # Observed at steps 2 and 5 only (a split whose kinematics were re-derived: the lone state at 5 has no
    # velocity); the baseline must use (x5 - x2) / (t5 - t2) = 2 m/s, not predict a standing agent.
    valid = [step in (2, 5) for step in range(NUM_STEPS)]
    scenarios, agents = _one_track([None] * NUM_STEPS, valid)
    end = _mode0_endpoint(scenarios, agents)
    horizon = 0.1 * (NUM_STEPS - 1) - 0.1 * 5
    np.testing.assert_allclose(end, [2.0 * 0.5 + 2.0 * horizon, 0.0], atol=1e-5)


def test_an_observed_velocity_is_used_as_it_is_and_a_single_observation_stands_still():
    valid = [step == 5 for step in range(NUM_STEPS)]
    scenarios, agents = _one_track([None] * NUM_STEPS, valid)
    np.testing.assert_allclose(_mode0_endpoint(scenarios, agents), [1.0, 0.0], atol=1e-6)
    scenarios, agents = _one_track([3.0] * NUM_STEPS, [True] * NUM_STEPS)
    horizon = 0.1 * (NUM_STEPS - 1) - 0.1 * CURRENT
    np.testing.assert_allclose(
        _mode0_endpoint(scenarios, agents), [2.0 * 0.1 * CURRENT + 3.0 * horizon, 0.0], atol=1e-5
    )
