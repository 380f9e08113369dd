"""The daemon's health lines on a manual clock: a starting cell only waits (info), a part
that worked and stops is warned about (then every REPEAT s), its return is said once."""

from vsd.daemon.health_log import LINK, SENSOR, Growth, HealthLog


def _run(log: HealthLog, states, kind=SENSOR, step=0.01):
    """The lines for a sequence of (working, duration) looks every ``step`` s."""
    lines, tick = [], 0
    for working, duration in states:
        for _ in range(round(duration / step)):
            now = tick * step  # counted, not summed: no drift of the clock
            line = log.look("dz1", working, now, kind)
            if line is not None:
                lines.append((round(now, 2), line.level, line.event))
            tick += 1
    return lines


def test_a_part_not_seen_yet_is_awaited_once_at_info_level():
    lines = _run(HealthLog(), [(False, 30.0)])
    assert lines == [(0.0, "info", "waiting for the sensor")]


def test_the_robot_awaited_then_linked_says_nothing_else():
    lines = _run(HealthLog(), [(False, 2.0), (True, 5.0)], kind=LINK)
    assert lines == [(0.0, "info", "waiting for the robot")]


def test_a_part_that_worked_and_stops_is_warned_about_every_repeat_and_its_return_said():
    lines = _run(HealthLog(repeat=10.0), [(True, 1.0), (False, 25.0), (True, 1.0)])
    assert [level for _, level, _ in lines] == ["warning", "warning", "warning", "info"]
    assert [t for t, _, _ in lines[:3]] == [1.0, 11.0, 21.0]
    assert lines[-1][2] == "sensor streaming again"


def test_a_second_outage_is_warned_about_at_once():
    lines = _run(HealthLog(repeat=10.0), [(True, 1.0), (False, 1.0), (True, 1.0), (False, 1.0)])
    assert [(t, level) for t, level, _ in lines] == [
        (1.0, "warning"),
        (2.0, "info"),
        (3.0, "warning"),
    ]


def test_a_counter_that_should_stay_still_is_said_when_it_grows_at_most_every_repeat():
    growth = Growth(repeat=10.0)
    assert growth.grew("foreign", 0, 0.0) == 0
    assert growth.grew("foreign", 3, 1.0) == 3  # said at once
    assert growth.grew("foreign", 9, 2.0) == 0  # held back inside the repeat time …
    assert growth.grew("foreign", 9, 11.5) == 6  # … then the growth since it was said
    assert growth.grew("foreign", 9, 30.0) == 0  # no growth: nothing to say
    assert growth.grew("foreign", 2, 31.0) == 2  # a restarted link counts from zero again
