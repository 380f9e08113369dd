"""How a stop of the 3964R stop-and-go training (and a control step over 3964R) waits for
its values, on a manual clock: a laser at 750 Hz and a 10 Hz camera (delay 0.02 s) whose
frames come late and in bursts, as on a loaded machine (load 15–20 on 2 cores refused 5 of
14 trainings with "hole_x has no values in the X step": the stop closed after 0.25 s).
A stop takes values measured after the robot stood plus ``STILL``; it waits as long as the
slowest signal's two periods and delay plus ``LATE_MARGIN``, no longer once every signal
has its values; a signal with no value at all by then fails the training, naming it."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import numpy as np
import pytest

import vsd.daemon.control as control
import vsd.daemon.jobs as jobs
import vsd.daemon.serial_jobs as serial_jobs
from drivers.sensor import Batch, Sample
from vsd.config import (
    ControlConfig,
    DofsConfig,
    GigeConfig,
    IdentificationConfig,
    OptoNcdtConfig,
    SignalConfig,
    TrainingConfig,
)
from vsd.daemon.control import STILL, Controller, ControlModel
from vsd.daemon.jobs import LATE_MARGIN, MIN_VALUES, POLL, FreshWait, JobFailedError
from vsd.daemon.serial_jobs import NOMINAL_ROWS, StopAndGoTraining
from vsd.daemon.signals import SignalHub
from vsd.trace import NOMINAL

LASER_RATE, CAMERA_RATE, CAMERA_DELAY = 750.0, 10.0, 0.02
STOOD = 1.0  # the robot asks (it stands) at this instant
SETTLING, STANDING = 5.0, 3.0  # what every sensor sees before STOOD + STILL, and after
NAMES = ["dz1", "hole_x"]


class Clock:
    def __init__(self, t: float = 0.0):
        self.t = t

    def monotonic(self) -> float:
        return self.t


def _config(trigger: str = "free", camera_rate: float = CAMERA_RATE) -> SimpleNamespace:
    """A cell's typed sections: the laser, the camera (its evaluated hole position stands in
    for a number the hub evaluates as a distance)."""
    return SimpleNamespace(
        signals={
            "dz1": SignalConfig(sensor="dz1", evaluation="distance"),
            "hole_x": SignalConfig(sensor="camera", evaluation="distance", delay=CAMERA_DELAY),
        },
        sensors={
            "dz1": OptoNcdtConfig(kind="optoncdt", url="/dev/null", rate=LASER_RATE),
            "camera": GigeConfig(kind="gige", host="127.0.0.1", rate=camera_rate, trigger=trigger),
        },
        dofs=DofsConfig(train=("X",)),
        training=TrainingConfig(range={"X": 1.0}),
        control=ControlConfig(tolerance={"X": 0.01}, timeout=20.0),
        identification=IdentificationConfig(),
        C=np.eye(2),
        control_signal_names=tuple(NAMES),
        cell=SimpleNamespace(name="test"),
    )


class Sensors:
    """The laser's values reach the hub as they are measured; each camera frame (exposed at
    ``k / CAMERA_RATE + 0.035``) at ``arrival(exposure)``, None: never. What a sensor sees
    changes from ``SETTLING`` to ``STANDING`` at ``STOOD + STILL``."""

    def __init__(self, clock: Clock, hub: SignalHub, arrival):
        self.clock, self.hub, self.arrival = clock, hub, arrival
        self.laser_done = self.camera_done = 0.0
        self.frames: list[tuple[float, float]] = []  # (arrival, exposure) still to come

    @staticmethod
    def seen(t: float) -> float:
        return STANDING if t > STOOD + STILL else SETTLING

    async def tick(self) -> None:
        now = self.clock.t = self.clock.t + POLL
        laser = np.arange(self.laser_done, now, 1 / LASER_RATE)[1:]
        if len(laser):
            values = np.array([self.seen(t) for t in laser])
            self.hub.on_batch(Batch("dz1", laser, values))
            self.laser_done = float(laser[-1])
        while self.camera_done + 1 / CAMERA_RATE <= now:
            self.camera_done += 1 / CAMERA_RATE
            exposure = self.camera_done + 0.035
            arrival = self.arrival(exposure)
            if arrival is not None:
                self.frames.append((arrival, exposure))
        for arrival, exposure in sorted(self.frames):
            if arrival <= now:  # stamped at its exposure (the camera's own clock)
                self.hub.on_sample(Sample("camera", exposure, self.seen(exposure - CAMERA_DELAY)))
        self.frames = [(a, e) for a, e in self.frames if a > now]
        await asyncio.sleep(0)


def _scene(monkeypatch, arrival):
    """The robot stands from ``STOOD`` on; the sensors have streamed since 0."""
    clock = Clock()
    for module in (jobs, serial_jobs, control):
        monkeypatch.setattr(module, "time", clock)
    config = _config()
    hub = SignalHub(config.signals, {n: s.delay for n, s in config.signals.items()})
    sensors = Sensors(clock, hub, arrival)

    async def until_stood():
        while clock.t < STOOD - 1e-9:
            await sensors.tick()

    asyncio.run(until_stood())
    daemon = SimpleNamespace(config=config, hub=hub, say=lambda _text: None)
    return clock, sensors, StopAndGoTraining(daemon, 3, sensors.tick)


def _in_bursts(until: float):
    """Frames exposed before ``until`` all arrive together at ``until`` (a loaded machine),
    later ones 50 ms after their exposure."""
    return lambda exposure: max(until, exposure + 0.05)


def test_the_wait_follows_each_signal_s_sensor_rate_and_delay():
    wait = FreshWait.of(_config(), NAMES)
    assert list(wait.needed) == [MIN_VALUES, MIN_VALUES]
    expected = [
        MIN_VALUES / LASER_RATE + LATE_MARGIN,
        MIN_VALUES / CAMERA_RATE + CAMERA_DELAY + LATE_MARGIN,
    ]
    np.testing.assert_allclose(wait.seconds, expected)
    slow = FreshWait.of(_config(camera_rate=2.0), NAMES)  # a 2 Hz camera waits a second more
    assert slow.seconds[1] == pytest.approx(MIN_VALUES / 2.0 + CAMERA_DELAY + LATE_MARGIN)
    # a software-triggered camera exposes one frame when the measurement asks for it
    triggered = FreshWait.of(_config(trigger="software", camera_rate=0.1), NAMES)
    assert list(triggered.needed) == [MIN_VALUES, 1]
    assert triggered.seconds[1] == pytest.approx(CAMERA_DELAY + LATE_MARGIN)


def test_a_stop_waits_for_camera_frames_that_come_late_in_a_burst(monkeypatch):
    wait = FreshWait.of(_config(), NAMES).seconds[1]
    burst = STOOD + STILL + wait - 0.1  # inside the camera's wait, far past the old 0.25 s
    clock, _, training = _scene(monkeypatch, _in_bursts(burst))
    asyncio.run(training.record("X", np.zeros(6)))
    ((_, _, s),) = training.blocks["X"]
    assert s.tolist() == [STANDING, STANDING]
    # it ended once the frames were in, not at the end of the wait
    assert burst <= clock.t <= burst + 3 * POLL


def test_a_stop_takes_only_values_measured_after_the_robot_stood_and_settled(monkeypatch):
    # frames arrive 0.3 s late: the ones exposed before the stop come in after it
    _, _, training = _scene(monkeypatch, lambda exposure: exposure + 0.3)
    asyncio.run(training.record("X", np.zeros(6)))
    ((_, _, s),) = training.blocks["X"]
    assert s.tolist() == [STANDING, STANDING]
    # both had values measured after the robot asked that saw it settle: not taken
    for name in NAMES:
        times, values = training.daemon.hub.rings[name].ordered()
        assert np.any((times > STOOD) & (values == SETTLING)), name


def test_a_silent_camera_fails_the_stop_by_name_once_its_wait_is_over(monkeypatch):
    last = STOOD - 0.3  # the camera went silent before the stop
    clock, _, training = _scene(monkeypatch, lambda e: e + 0.05 if e < last else None)
    with pytest.raises(JobFailedError) as failed:
        asyncio.run(training.record("X", np.zeros(6)))
    assert failed.value.event == "sensor_failed"
    assert "hole_x" in failed.value.reason and "dz1" not in failed.value.reason
    assert "X" not in training.blocks
    # no hang, and not early: the camera's whole wait, then the two looks after it
    wait = FreshWait.of(_config(), NAMES).seconds[1]
    assert STOOD + STILL + wait <= clock.t <= STOOD + STILL + wait + 4 * POLL


def test_a_late_camera_s_frames_fill_every_instant_of_the_nominal_step(monkeypatch):
    _, _, training = _scene(monkeypatch, lambda exposure: exposure + 0.4)
    asyncio.run(training.nominal(np.zeros(6)))
    rows = training.blocks[NOMINAL]
    values = np.array([v for _, _, v in rows])
    assert len(rows) == NOMINAL_ROWS and np.all(values == STANDING)


def test_a_control_step_over_3964r_waits_for_the_late_camera_too(monkeypatch):
    wait = FreshWait.of(_config(), NAMES).seconds[1]
    burst = STOOD + STILL + wait - 0.1
    _, sensors, training = _scene(monkeypatch, _in_bursts(burst))
    daemon = training.daemon
    F = np.array([[1.0, 1.0]])
    model = ControlModel(["X"], ["X"], NAMES, F, np.linalg.pinv(F), np.zeros(2), np.ones(2))
    controller = Controller(None, daemon.hub, model, daemon.config, lambda _text: None)
    s = asyncio.run(controller.measure_standing(sensors.tick))
    assert s.tolist() == [STANDING, STANDING]
