"""The form deviation (thesis 4.7) ends a job whose signals the pose cannot explain. Its
message must say which of the two likely causes it is: a part that differs from the trained
one, or a part so far off that the signals left the linear range the model was trained in
(there the model explains nothing, whatever the part)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vsd.daemon.control import Controller, ControlModel
from vsd.daemon.jobs import JobFailedError
from vsd.model_store import recorded_ranges

F = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.02]])
S0 = np.array([10.0, 12.0, 8.0, 10.5])
NAMES = ["d1", "d2", "d3", "d4"]
RANGES = {"X": (-1.5, 1.5), "Y": (-1.5, 1.5), "Z": (-1.2, 1.4)}


def _config() -> SimpleNamespace:
    return SimpleNamespace(
        C=np.eye(len(NAMES)),
        control=SimpleNamespace(
            gain=0.7,
            tolerance=dict.fromkeys("XYZ", 0.01),
            hold=0.12,
            envelope=dict.fromkeys("XYZ", 3.0),
            form_deviation_limit=0.2,
            timeout=20.0,
            link_timeout=1.0,
        ),
        identification=SimpleNamespace(max_condition=100.0),
        signals={n: SimpleNamespace(sensor=n) for n in NAMES},
        sensors={n: SimpleNamespace(rate=500.0) for n in NAMES},
    )


def _controller(linear_range) -> Controller:
    stored = SimpleNamespace(
        dofs=["X", "Y", "Z"],
        signals=NAMES,
        F=F,
        J=np.linalg.pinv(F),
        s0=S0,
        noise=np.ones(len(NAMES)),
        quality={} if linear_range is None else {"linear_range": linear_range},
    )
    model = ControlModel.of(stored, ["X", "Y", "Z"])
    robot = SimpleNamespace(target=np.zeros(6), silent_for=lambda: 0.0)
    return Controller(robot, SimpleNamespace(names=NAMES), model, _config(), lambda *_: None)


def _signals(deviation, unexplained) -> np.ndarray:
    """What the sensors give for a robot ``deviation`` off the trained pose, with one
    signal ``unexplained`` off what any pose gives."""
    return S0 + F.T @ np.asarray(deviation, float) + np.array([0.0, 0.0, 0.0, unexplained])


def _failure(controller: Controller, s: np.ndarray) -> str:
    with pytest.raises(JobFailedError) as failed:
        controller.decide(s)
    return str(failed.value)


def test_a_part_inside_the_trained_range_that_the_pose_cannot_explain_differs():
    message = _failure(_controller(RANGES), _signals([0.4, -0.3, 0.2], 0.6))
    assert message.startswith("form deviation: ")
    assert "the part differs from the trained one" in message
    assert "linear range" not in message


def test_a_part_beyond_the_trained_linear_range_is_named_as_such():
    message = _failure(_controller(RANGES), _signals([0.4, -0.3, 1.9], 0.6))
    assert message.startswith("form deviation: ")
    assert "Z" in message and "outside the linear range it was trained in" in message
    assert "-1.2" in message and "+1.4" in message  # the trained range, as trained
    assert "the part differs from the trained one" not in message


def test_an_older_model_without_recorded_ranges_keeps_the_plain_message():
    message = _failure(_controller(None), _signals([0.4, -0.3, 1.9], 0.6))
    assert "the part differs from the trained one" in message


@pytest.mark.parametrize(
    "broken",
    [
        {"Z": [1.0]},
        {"Z": ["a", "b"]},
        {"Z": [float("nan"), 1.0]},
        "ranges",
        {"Z": [2.0, 1.0]},
        {"Z": [-(10**400), 10**400]},
        {"Z": [True, 2.0]},
    ],
)
def test_malformed_recorded_ranges_are_ignored(broken):
    message = _failure(_controller(broken), _signals([0.4, -0.3, 1.9], 0.6))
    assert "the part differs from the trained one" in message


def test_a_model_signal_that_works_still_converges_without_a_failure():
    controller = _controller(RANGES)
    step = controller.decide(_signals([0.4, -0.3, 0.2], 0.0))
    assert np.allclose(step.error, [0.4, -0.3, 0.2]) or np.allclose(step.error, [-0.4, 0.3, -0.2])


_json = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=10**300)
    | st.floats()
    | st.text(max_size=3),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=2), inner),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(quality=st.one_of(_json, st.dictionaries(st.just("linear_range"), _json)))
def test_whatever_a_stored_quality_record_holds_only_well_formed_ranges_come_out(quality):
    ranges = recorded_ranges(quality, ["X", "Y", "Z"])
    assert set(ranges) <= {"X", "Y", "Z"}
    for low, high in ranges.values():
        assert np.isfinite(low) and np.isfinite(high) and low <= high
