"""What the daemon says about the health of its sensors and its robot link.

Before the first contact a part is only awaited: one info line ("waiting for …"), no
warning — a cell that is starting is not broken. A warning comes only when something that
worked stops, and again every ``REPEAT`` seconds while it stays down; its return is one
info line. The decisions take ``now`` as an input, so they are tested on a manual clock,
and nothing is built for the log while nothing changes (the daemon looks 100 times a
second).
"""

from __future__ import annotations

from dataclasses import dataclass, field

REPEAT = 10.0  # s between warnings about a part that stays down


@dataclass(frozen=True)
class Line:
    level: str  # "info" | "warning"
    event: str
    subject: str  # the sensor's name, or "link"


@dataclass(frozen=True)
class Kind:
    waiting: str
    down: str
    back: str


SENSOR = Kind("waiting for the sensor", "sensor not streaming", "sensor streaming again")
LINK = Kind("waiting for the robot", "robot link down", "robot link back")


@dataclass
class _Part:
    seen: bool = False  # it has worked once
    down_since: float | None = None  # it is down (after having worked) since then
    warned_at: float = float("-inf")
    waiting_said: bool = False


@dataclass
class HealthLog:
    repeat: float = REPEAT
    _parts: dict[str, _Part] = field(default_factory=dict)

    def look(self, subject: str, working: bool, now: float, kind: Kind) -> Line | None:
        """The line to log now about ``subject``, if any."""
        part = self._parts.setdefault(subject, _Part())
        if working:
            back = part.down_since is not None
            part.seen, part.down_since, part.warned_at = True, None, float("-inf")
            return Line("info", kind.back, subject) if back else None
        if not part.seen:
            if part.waiting_said:
                return None
            part.waiting_said = True
            return Line("info", kind.waiting, subject)
        if part.down_since is None:
            part.down_since = now
        if now - part.warned_at < self.repeat:
            return None
        part.warned_at = now
        return Line("warning", kind.down, subject)


@dataclass
class Growth:
    """A counter that should stay still (datagrams from another sender, a robot session
    from a new port): how much it grew since it was last said, said at most every
    ``repeat`` seconds."""

    repeat: float = REPEAT
    _said: dict[str, tuple[int, float]] = field(default_factory=dict)

    def grew(self, name: str, value: int, now: float) -> int:
        """The growth to say now (0: nothing to say)."""
        said, at = self._said.get(name, (0, float("-inf")))
        if value < said:  # the counter started over (a restarted link process)
            said = 0
        if value == said or now - at < self.repeat:
            self._said.setdefault(name, (said, at))
            return 0
        self._said[name] = (value, now)
        return value - said
