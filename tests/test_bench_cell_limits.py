"""The control benchmark's limits (benchmarks/bench_cell.py): the travel a job made and
the pace and frame floors of an async job, from its run record."""

import math

import pytest

from benchmarks.bench_cell import frame_floor, pace_floor, physical_limit, travel_limit
from vsd.daemon.async_control import SETTLE

CONTROL = {"dofs": ["X", "Y"], "rate_per_s": {"X": 5.0, "Y": 5.0}, "hold": 0.12}


def _cycle(start, end, timeline=()):
    """A cycle whose job started at the correction ``start`` and ended at ``end``."""
    first_total = [s + 0.1 for s in start]  # its first step moved 0.1 in each DOF
    return {
        "offset": [0.2, -0.1],
        "record": {
            "steps": [
                {"total": first_total, "correction": [0.1, 0.1]},
                {"total": list(end), "correction": [0.0, 0.0]},
            ],
            "timeline": list(timeline),
        },
    }


def test_the_travel_limit_counts_from_the_correction_the_job_started_at():
    # the previous part left the correction at (−0.8, 0): this part at +0.2 needs 1.0 mm in X
    cycle = _cycle([-0.8, 0.0], [0.2, -0.1])
    assert travel_limit(cycle, CONTROL) == pytest.approx(1.0 / 5.0 + 0.12)
    # the limit counts the part's offset only, as if the job started from zero
    assert physical_limit(cycle, CONTROL) == pytest.approx(0.2 / 5.0 + 0.12)


def test_the_travel_limit_needs_rates_and_a_record():
    assert math.isnan(travel_limit(_cycle([0, 0], [1, 1]), {**CONTROL, "rate_per_s": {}}))
    assert math.isnan(travel_limit({"offset": [0.1, 0.1]}, CONTROL))


def test_the_pace_floor_adds_the_first_sample_the_travel_settle_hold_and_latency():
    timeline = [
        {"at": 0.03, "event": "reference", "data": 0.03},
        {"at": 0.14, "event": "sample", "data": 0.10, "begin": 0.03, "still": True},
        {"at": 0.25, "event": "sample", "data": 0.20, "begin": 0.10, "still": False},
        {"at": 0.36, "event": "sample", "data": 0.30, "begin": 0.20, "still": True},
    ]
    cycle = _cycle([0.0, 0.0], [0.5, 0.0], timeline)
    latency = 0.05  # the median of 0.04, 0.05, 0.06
    expected = 0.14 + (0.5 / 5.0 + 0.12) + SETTLE + latency
    assert pace_floor(cycle, CONTROL) == pytest.approx(expected)


def test_no_pace_floor_without_samples():
    assert math.isnan(pace_floor(_cycle([0.0, 0.0], [0.5, 0.0]), CONTROL))


def test_the_frame_floor_meets_the_hold_only_on_a_frame_of_the_jobs_grid():
    # frames every 0.1 s from 0.10 (a second sample of one frame, 2 ms later, is no period)
    timeline = [
        {"at": 0.14, "event": "sample", "data": 0.10, "begin": 0.03, "still": True},
        {"at": 0.142, "event": "sample", "data": 0.102, "begin": 0.10, "still": True},
        {"at": 0.24, "event": "sample", "data": 0.20, "begin": 0.102, "still": False},
        {"at": 0.34, "event": "sample", "data": 0.30, "begin": 0.20, "still": True},
    ]
    cycle = _cycle([0.0, 0.0], [0.5, 0.0], timeline)
    latency = 0.04
    # decided at 0.14, arrived 0.1 s later, stood SETTLE on: the hold from 0.26 is met by
    # the first frame 0.12 s after that, the one at 0.40
    since = 0.10 + latency + 0.5 / 5.0 + SETTLE
    frame = 0.10 + math.ceil(round((since + 0.12 - 0.10) / 0.1, 9)) * 0.1
    assert frame_floor(cycle, CONTROL) == pytest.approx(frame + latency)
    assert frame_floor(cycle, CONTROL) >= pace_floor(cycle, CONTROL) - 1e-9
    assert math.isnan(frame_floor(_cycle([0.0, 0.0], [0.5, 0.0], timeline[:1]), CONTROL))
