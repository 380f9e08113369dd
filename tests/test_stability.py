"""The loop's stability limit with delay (issue 20): the characteristic polynomial's verdict
against a simulation of the loop on the RSI cycle's grid (the robot reaches each target
within a cycle, the data are taken every sample period and decided on after the delay, the
pose paired at the data's instant plus a misalignment), and the configuration check that
refuses a gain the analysis says oscillates."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from tests.test_simulate import _config_file
from vsd.config import ConfigError, load_config
from vsd.control.stability import gain_limit, loop_timing, spectral_radius, stable


def simulate(gain: float, period: int, delay: int, misaligned: int, samples: int = 400):
    """|error| per sample of the loop on a grid of cycles: a sample every ``period`` cycles,
    its data ``delay`` cycles old, the pose paired ``misaligned`` cycles after the data's
    instant; the robot at the newest target from the next cycle on."""
    p = np.zeros(samples * period + 1)
    target = 0.0
    errors = []
    for n in range(len(p) - 1):
        if n % period == 0 and n >= delay:
            data = n - delay
            errors.append(abs(1.0 - p[data]))
            target = p[data + misaligned] + gain * (1.0 - p[data])
        p[n + 1] = target
    return np.array(errors)


@pytest.mark.parametrize("delay", [1, 2, 3, 5])
@pytest.mark.parametrize("gain", [0.2, 0.5, 0.7, 0.9, 1.0, 1.3, 1.9])
@pytest.mark.parametrize("pairing", ["exact", "one", "none"])
def test_the_polynomial_says_what_the_simulated_loop_does(delay, gain, pairing):
    period = 5  # cycles per sample; the delay a whole number of samples
    m = {"exact": 0, "one": 1, "none": delay}[pairing]
    radius = spectral_radius(gain, delay, m)
    errors = simulate(gain, period, delay * period, m * period)
    tail = errors[-50:]
    if radius < 0.97:
        assert tail.max() < 1e-3, (radius, tail.max())
    elif radius > 1.03:
        assert tail.max() > 10, (radius, tail.max())


def test_pairing_makes_the_limit_independent_of_the_delay_and_without_it_falls():
    for d in (1, 2, 3, 6):
        assert gain_limit(d, 0) == pytest.approx(2.0, abs=1e-6)
    for d in (1, 2, 3):  # the closed form of the unpaired loop
        assert gain_limit(d, d) == pytest.approx(2 * math.sin(math.pi / (2 * (2 * d + 1))), 1e-6)


def test_the_limit_is_one_interval_from_zero():
    for d, m in ((1, 0.5), (2, 0.5), (3, 0.5), (2, 2), (4, 1.5)):
        limit = gain_limit(d, m)
        for k in np.linspace(0.01, 2.5, 120):
            assert stable(k, d, m) == (k < limit - 1e-6) or abs(k - limit) < 1e-3, (d, m, k)


def test_half_a_sample_off_is_more_cautious_than_exact_pairing_and_not_than_none():
    for d in (1, 2, 3, 4):
        assert gain_limit(d, 0.5) <= gain_limit(d, 0) + 1e-9
        assert gain_limit(d, 0.5) >= gain_limit(d, d) - 1e-9


def test_the_built_in_cells_timing():
    # its camera's frames are stamped at their exposure (delay 0): one RSI cycle of age
    timing = loop_timing({"camera": 10.0, "dz1": 750.0}, {"hole_x": 0.0, "dz1": 0.0}, 0.004)
    assert timing.pace == "camera" and timing.period == pytest.approx(0.1)
    assert timing.delay_samples == 1 and timing.limit() == pytest.approx(1.5, abs=1e-6)


def _with(tmp_path, control: str, camera_rate: float = 10, delay: float = 0.0):
    path = _config_file(tmp_path)
    text = path.read_text()
    text = text.replace("control:\n  gain: 0.7", f"control:\n{control}")
    text = text.replace("rate: 10, pixel_format", f"rate: {camera_rate:g}, pixel_format")
    text, count = re.subn(
        r"scale: 0\.575, delay: [0-9.]+\}", f"scale: 0.575, delay: {delay:g}}}", text
    )
    assert count == 2  # hole_x and hole_y
    path.write_text(text)
    return path


def test_a_gain_the_analysis_says_oscillates_is_refused_in_async_with_one_line(tmp_path):
    # a 25 Hz camera 60 ms late: two samples of delay, the limit is Kp < 1 in async
    path = _with(tmp_path, "  gain: 1.0", camera_rate=25, delay=0.06)
    with pytest.raises(ConfigError) as refused:
        load_config(path)
    lines = [p for p in refused.value.problems if "control.gain" in p]
    assert len(lines) == 1 and "oscillates" in lines[0] and "camera" in lines[0], lines
    load_config(_with(tmp_path, "  gain: 0.9", camera_rate=25, delay=0.06))
    load_config(_with(tmp_path, "  mode: sync\n  gain: 1.0", camera_rate=25, delay=0.06))
    load_config(_with(tmp_path, "  gain: 1.0"))  # the built-in camera: one sample late
