"""The output predictor's rows (onboard.estimation.carried_states) against a list of arrays doing the
same: appends past the capacity (compaction and growth), drops, corrections with the floor."""

from __future__ import annotations

import numpy as np

from onboard.estimation.carried_states import CarriedStates

FLOORED = slice(1, 3)


def test_rows_follow_a_list_of_arrays_through_appends_drops_and_corrections() -> None:
    rng = np.random.default_rng(3)
    rows = CarriedStates(4, capacity=4)
    times, states, positions = [0], [rng.normal(size=4)], [rng.normal(size=2)]
    rows.reset(0, states[0], positions[0])
    for step in range(1, 200):
        state, position = rng.normal(size=4), rng.normal(size=2)
        rows.append(step, state, position)
        times.append(step)
        states.append(state.copy())
        positions.append(position.copy())
        # Sometimes a long stall (the rows pile up: the array grows), mostly one row dropped a step.
        if step % 50 > 40:
            continue
        drop = 1 if len(times) > 3 else 0
        rows.drop_first(drop)
        del times[:drop], states[:drop], positions[:drop]
        error, position_error = rng.normal(size=4), rng.normal(size=2)
        rows.correct(error, position_error, FLOORED, 0.5)
        for j in range(len(states)):
            states[j] = states[j] + error
            np.maximum(states[j][FLOORED], 0.5, out=states[j][FLOORED])
            positions[j] = positions[j] + position_error
        assert rows.times == times
        assert len(rows) == len(times)
        for j in range(len(times)):
            np.testing.assert_array_equal(rows.state(j), states[j])
            np.testing.assert_array_equal(rows.position(j), positions[j])
        np.testing.assert_array_equal(rows.state(-1), states[-1])
        np.testing.assert_array_equal(rows.position(-1), positions[-1])


def test_index_finds_a_row_by_its_time_or_none() -> None:
    rows = CarriedStates(2)
    rows.reset(100, np.zeros(2), np.zeros(2))
    rows.append(120, np.ones(2), np.ones(2))
    assert rows.index(100) == 0
    assert rows.index(120) == 1
    assert rows.index(110) is None
    assert rows.index(130) is None
    rows.drop_first(1)
    assert rows.index(120) == 0
    assert rows.index(100) is None
