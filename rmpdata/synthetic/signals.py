"""Traffic-signal states of a synthetic scene: split-phase lights per junction arm (green / arrow, yellow, all-red in turn)."""

from __future__ import annotations

import numpy as np

from rmpdata.arrays import Int8Array
from rmpdata.synthetic.config import _STATE_CODE, SceneConfig
from rmpdata.synthetic.network import _Network

# --------------------------------------------------------------------------------------------------
# Traffic signals


def _signal_states(net: _Network, rng: np.random.Generator, cfg: SceneConfig) -> Int8Array:
    """Signal state codes, (L, T) int8, of the signalised lanes ``net.signal_lanes`` at every step.

    Split phasing: each arm in turn gets green (arrow_go on its left-turn lane), 3 s yellow, then 2-3 s
    all-red; the cycle starts at a random offset. Movements of different arms never run together.
    """
    groups = net.signal_groups.get(0, [])
    lanes = [net.lanes[i] for i in net.signal_lanes]
    if not lanes:
        return np.zeros((0, cfg.num_steps), dtype=np.int8)
    # Phase kinds: 0 green, 1 yellow, 2 all red.
    durations, phase_group, phase_kind = [], [], []
    for g in range(len(groups)):
        for kind, length in enumerate((float(rng.uniform(8.0, 16.0)), 3.0, float(rng.uniform(2.0, 3.0)))):
            durations.append(length)
            phase_group.append(g)
            phase_kind.append(kind)
    ends = np.cumsum(durations)
    cycle = float(ends[-1])
    times = (np.arange(cfg.num_steps) * cfg.dt + rng.uniform(0.0, cycle)) % cycle
    phase = np.minimum(np.searchsorted(ends, times, side="right"), len(ends) - 1)
    active_group = np.asarray(phase_group)[phase]
    active_kind = np.asarray(phase_kind)[phase]
    c = _STATE_CODE
    # table[movement][phase kind] -> state while the lane's group is active.
    arrows = np.array([c["arrow_go"], c["arrow_caution"], c["arrow_stop"]])
    balls = np.array([c["go"], c["caution"], c["stop"]])
    states = np.empty((len(lanes), cfg.num_steps), dtype=np.int8)
    for row, lane in enumerate(lanes):
        assert lane.signal is not None  # only signalised lanes are passed in
        _, group, movement = lane.signal
        table = arrows if movement == "left_pocket" else balls
        states[row] = np.where(active_group == group, table[active_kind], table[2])
    return states
