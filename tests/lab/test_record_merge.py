"""Merging the experiments' per-unit records (one unit per seed and worker process)."""

from __future__ import annotations

import pytest

from tpc_hw.sim_backends.lab.experiments import Record


def test_rows_append_per_seed_and_one_off_results_travel_in_extra() -> None:
    first, second = Record(), Record()
    first.rows["4d"] = [0.5]
    second.rows["4d"] = [0.75]
    first.policies["p"] = object()  # the first unit has its own plots/policies ...
    evaluation = object()  # ... and a one-off result (e.g. (e)'s classifier) arrives later
    second.extra["classifier"] = evaluation
    first.merge(second)
    assert first.rows["4d"] == [0.5, 0.75]
    assert first.extra["classifier"] is evaluation
    third = Record()
    third.extra["classifier"] = object()
    first.merge(third)
    assert first.extra["classifier"] is evaluation  # the first one wins
    # a one-off result put in rows (the other way) is refused, not silently kept or extended
    fourth = Record()
    fourth.rows["classifier"] = evaluation
    with pytest.raises(TypeError, match="extra"):
        first.merge(fourth)
    assert "classifier" not in first.rows
