"""``vsd link-test``: the robot link on its own, answering zero corrections (never motion),
with live figures and a verdict a person understands.

RSI: the real link process (the daemon's own), so the figures are the daemon's: telegrams,
cycle time and jitter from the receive times, reply latency at the socket, late replies
(the robot's own Delay counter, and our replies slower than a cycle), bad telegrams,
missed cycles, the IPOC step (latency and cycle figures over the newest 65,536 telegrams,
the link's rings; the counters over the whole test).
3964R: the serial link answers HELLO with READY and every TRAIN, CORR or NOMINAL with FAIL, so the
robot program stops without moving; the figures are the 3964R engine's (blocks, repeats,
NAKs, BCC errors, timeouts).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time

import numpy as np

from vsd.config import CellConfig, RsiLinkConfig

TEST_MESSAGE = "vsd: link test, no motion"


def _percentiles(values: np.ndarray) -> dict:
    if len(values) == 0:
        return {"p50": None, "p99": None, "p999": None, "max": None}
    p50, p99, p999 = np.percentile(values, [50, 99, 99.9])
    return {"p50": float(p50), "p99": float(p99), "p999": float(p999), "max": float(values.max())}


class RobotWatch:
    """What the robot's telegrams tell over the test, from the link's snapshots (sans-IO:
    fed recorded ones in the tests). ``late``: the robot's Delay steps while this link
    served it — from the first telegram after the first answered one (what the robot
    counted before, sending into the void or waiting for our first reply, is the link's
    start); a new RSI session (its Delay from zero again) adds what it counted.
    ``ipoc_step``: the median IPOC step per telegram between snapshots (a mean would carry
    the robot's own stalls). ``inherited_losses``: sessions that broke off within the
    robot's Timeout of the test's first telegram, having counted Delay before our first
    reply (sending into the void): their faulty run began before this link listened."""

    def __init__(self, timeout_cycles: int = 100) -> None:
        self.timeout_cycles = timeout_cycles
        self.late = 0
        self.inherited_losses = 0
        self._void: bool | None = None  # the robot had counted Delay before we answered
        self._delay: int | None = None  # the Delay last seen, once the base is set
        self._last: tuple[int, int, int] | None = None  # IPOC, telegrams, links lost
        self._steps: list[float] = []

    def see(self, ipoc: int, telegrams: int, replies: int, delay: int, lost: int) -> None:
        if not ipoc or replies == 0:
            return
        ipoc, telegrams, delay, lost = int(ipoc), int(telegrams), int(delay), int(lost)
        if self._void is None:
            self._void = delay > 0
        if self._delay is None:
            if telegrams >= 2:  # the newest came after the first answered one
                self._delay = delay
        elif delay < self._delay:  # a new session: its Delay counts from its RSI_ON
            self.late += delay
            self._delay = delay
        else:
            self.late += delay - self._delay
            self._delay = delay
        last, self._last = self._last, (ipoc, telegrams, lost)
        before = last[2] if last is not None else 0
        if lost > before and self._void and telegrams <= self.timeout_cycles + 1:
            self.inherited_losses += lost - before
            self._void = False  # the next session is this link's own
        if last is not None and telegrams > last[1] and ipoc > last[0] and lost == last[2]:
            self._steps.append((ipoc - last[0]) / (telegrams - last[1]))

    @property
    def ipoc_step(self) -> int | None:
        return round(float(np.median(self._steps))) if self._steps else None


def rsi_figures(
    state, latencies, arrivals, cycle: float, start: dict, duration: float, watchdog=None
) -> dict:
    """The link-test report from the link's state and rings (pure: tested on its own);
    ``watchdog``: the silence (s) after which the link counts as lost."""
    counters = state.counters
    intervals = np.diff(arrivals) if len(arrivals) > 1 else np.zeros(0)
    # silences between two telegrams long enough to lose the link: what a loss needs
    silences = int(np.count_nonzero(intervals > watchdog)) if watchdog else 0
    measured = float(np.median(intervals)) if len(intervals) else None
    jitter = float(np.percentile(np.abs(intervals - measured), 99)) if measured else None
    telegrams = counters["telegrams"] - start["telegrams"]
    watch: RobotWatch = start["watch"]
    slow = int(np.count_nonzero(latencies >= cycle))
    robot_late = watch.late
    return {
        "link": state.link,
        "duration_s": duration,
        "telegrams": telegrams,
        "replies": counters["replies"] - start["replies"],
        "bad_telegrams": counters["bad_telegrams"] - start["bad_telegrams"],
        "late": max(slow, robot_late),
        "late_seen_by_robot": robot_late,
        "replies_slower_than_cycle": slow,
        "missed_cycles": counters["missed_cycles"] - start["missed_cycles"],
        "ipoc_jumps": counters["ipoc_jumps"] - start["ipoc_jumps"],
        "links_lost": counters["links_lost"] - start["links_lost"] - watch.inherited_losses,
        "silences": silences,
        # a session the robot began before the link listened, broken off on its own count
        "links_lost_before_served": watch.inherited_losses,
        "refused_connections": counters["refused_connections"],
        "foreign_datagrams": counters["foreign_datagrams"],
        "configured_cycle_s": cycle,
        "cycle_s": measured,
        "cycle_jitter_p99_s": jitter,
        "reply_latency_s": _percentiles(latencies),
        "ipoc_step": watch.ipoc_step,
        "pose": [round(v, 4) for v in state.rist],
        "realtime": state.realtime,
    }


BUDGET_TELEGRAMS = 10_000  # at most one late reply in this many (a shorter test allows one)


def rsi_verdict(figures: dict, link_kind: str, robot: str, port: int) -> tuple[bool, str, list]:
    """(ready, one sentence, the problems with what to do about each)."""
    problems = []
    n = figures["telegrams"]
    if n == 0:
        if figures["foreign_datagrams"] or figures["refused_connections"]:
            problems.append(
                f"telegrams came from an address other than {robot} "
                f"({figures['foreign_datagrams']} datagrams, "
                f"{figures['refused_connections']} connections refused): "
                "check robot.rsi.robot_address"
            )
        else:
            problems.append(
                f"no telegram from {robot} on {link_kind} port {port}: check the robot's "
                "IP_NUMBER and PORT (vsd export-robot-config), the cable and firewall, and "
                "that the robot program has reached RSI_ON"
            )
        return False, f"no robot: {problems[0]}", problems
    cycle, measured = figures["configured_cycle_s"], figures["cycle_s"]
    if measured and abs(measured - cycle) > 0.2 * cycle:
        problems.append(
            f"the robot sends every {measured * 1e3:.1f} ms but robot.rsi.cycle is "
            f"{cycle * 1e3:g} ms: make them agree (IPO_FAST is 4 ms, IPO 12 ms)"
        )
    if figures["bad_telegrams"]:
        problems.append(
            f"{figures['bad_telegrams']} telegrams could not be read: compare the robot's "
            "SEND elements with the exported configuration"
        )
    late, allowed = figures["late"], max(1, n // BUDGET_TELEGRAMS)
    if late > allowed:
        problems.append(
            f"{late} of {n} replies late (the budget is {allowed}): give the link real-time "
            "priority (robot.rsi.realtime_priority, CAP_SYS_NICE) and a CPU of its own "
            "(robot.rsi.cpu), see docs/cell-pc-setup.md"
        )
    if figures["links_lost"]:
        quiet = figures.get("silences", 0)
        why = f" (the robot fell silent {quiet} times past the watchdog)" if quiet else ""
        problems.append(f"the link broke {figures['links_lost']} times during the test{why}")
    if figures["missed_cycles"]:
        problems.append(f"{figures['missed_cycles']} telegrams never arrived (IPOC gaps)")
    where = f"{measured * 1e3:.0f} ms cycle" if measured else "one telegram"
    head = f"robot connected, {where}, {late} late in {n}"
    if n < BUDGET_TELEGRAMS:  # one late reply more or less decides nothing yet
        seconds = math.ceil(BUDGET_TELEGRAMS * cycle)
        head += (
            f" (too short to judge the budget of 1 late reply in {BUDGET_TELEGRAMS:,}: "
            f"that takes {BUDGET_TELEGRAMS:,} telegrams, --duration {seconds})"
        )
    if problems:
        return False, f"{head}: not ready — {problems[0]}", problems
    return True, f"{head}: link ready", problems


def figures_line(figures: dict) -> str:
    """The whole test in one line: reply latency percentiles, cycle and jitter."""
    ms = {k: v * 1e3 for k, v in figures["reply_latency_s"].items()}
    return (
        f"reply latency p50 {ms['p50']:.3f} ms, p99 {ms['p99']:.3f} ms, p99.9 {ms['p999']:.3f} "
        f"ms, max {ms['max']:.3f} ms; cycle {figures['cycle_s'] * 1e3:.2f} ms, jitter p99 "
        f"{figures['cycle_jitter_p99_s'] * 1e3:.2f} ms; {figures['missed_cycles']} missed, "
        f"{figures['bad_telegrams']} bad, IPOC +{figures['ipoc_step']}; "
        f"{'real-time priority' if figures['realtime'] else 'no real-time priority'}"
    )


def _live_line(figures: dict) -> str:
    latency = figures["reply_latency_s"]
    p99 = f"{latency['p99'] * 1e3:.2f} ms" if latency["p99"] is not None else "-"
    cycle = f"{figures['cycle_s'] * 1e3:.2f} ms" if figures["cycle_s"] else "-"
    jitter = f"±{figures['cycle_jitter_p99_s'] * 1e3:.2f}" if figures["cycle_jitter_p99_s"] else ""
    pose = " ".join(f"{v:.3f}" for v in figures["pose"])
    return (
        f"{figures['link']:<6} telegrams {figures['telegrams']:>6}  cycle {cycle}{jitter}  "
        f"reply p99 {p99}  late {figures['late']}  bad {figures['bad_telegrams']}  "
        f"missed {figures['missed_cycles']}  IPOC +{figures['ipoc_step'] or '?'}  "
        f"RIst {pose}"
    )


async def run_rsi(config: CellConfig, duration: float, show) -> dict:
    from drivers.kuka_rsi.process import RsiLink
    from vsd.daemon.rsi_jobs import link_config

    rsi = config.robot.rsi
    settings = dataclasses.replace(
        link_config(rsi, config.control), messages=(TEST_MESSAGE,), job_input=None
    )
    link = RsiLink(settings).start()
    try:
        link.set_status(0, 1)  # no target is ever set: every reply is a zero correction
        first = link.state()
        start = {key: first.counters[key] for key in first.counters}
        start["watch"] = watch = RobotWatch(rsi.timeout_cycles)
        began = time.monotonic()
        next_line = began + 1.0
        while (now := time.monotonic()) < began + duration:
            # often until the Delay base is set (it should be the robot's second telegram)
            wait = 0.1 if watch.ipoc_step is not None else rsi.cycle / 2
            await asyncio.sleep(min(wait, max(0.0, began + duration - now)))
            c = (state := link.state()).counters
            watch.see(state.ipoc, c["telegrams"], c["replies"], c["robot_delay"], c["links_lost"])
            if time.monotonic() >= next_line:
                next_line += 1.0
                show(_live_line(_figures(link, rsi, start, time.monotonic() - began)))
        figures = _figures(link, rsi, start, time.monotonic() - began)
        figures["notes"] = link.notes
    finally:
        link.close()
    kind = f"rsi-{rsi.transport}"
    ready, summary, problems = rsi_verdict(figures, rsi.transport, rsi.robot_address, rsi.port)
    return {"kind": kind, "ready": ready, "summary": summary, "problems": problems, **figures}


def _figures(link, rsi: RsiLinkConfig, start: dict, elapsed: float) -> dict:
    state = link.state()
    count = state.counters["latency_count"] - start["latency_count"]
    latencies = link.latencies()[-count:] if count > 0 else np.zeros(0)
    arrivals = link.arrivals()[-count:] if count > 0 else np.zeros(0)
    watchdog = link.config.endpoint.watchdog_cycles * rsi.cycle
    return rsi_figures(state, latencies, arrivals, rsi.cycle, start, round(elapsed, 3), watchdog)


async def run_3964r(config: CellConfig, duration: float, show) -> dict:
    from drivers.serial3964.link import RobotChannel
    from drivers.serial3964.telegrams import fail, ready
    from vsd.daemon.serial_jobs import serial_link

    serial = config.robot.serial
    link = serial_link(serial)
    await link.open()
    channel = RobotChannel(link)
    seen: list[str] = []
    began = time.monotonic()

    async def answer_all():
        while True:
            telegram = await channel.request()
            seen.append(telegram.verb)
            show(f"robot sent {telegram.verb}")
            if telegram.verb == "HELLO":
                await channel.answer(ready("LINKTEST"))
            elif telegram.verb in ("TRAIN", "CORR", "NOMINAL"):
                await channel.answer(fail("LINKTEST", "link test: no motion"))

    task = asyncio.create_task(answer_all())
    try:
        await asyncio.sleep(duration)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        counters = dataclasses.asdict(link.engine.counters)
        await link.close()
    figures = {
        "duration_s": round(time.monotonic() - began, 3),
        "telegrams": len(seen),
        "verbs": sorted(set(seen)),
        "bad_telegrams": channel.bad_telegrams,
        "repeated_requests": channel.repeated_requests,
        **counters,
    }
    problems = []
    if not seen:
        problems.append(
            f"no telegram on {serial.port}: check the cable (null modem), the robot's port "
            f"settings (serial.ini from vsd export-robot-config: {serial.baudrate} baud, "
            f"8{serial.parity}{serial.stopbits}) and that vsd_3964r is running"
        )
    if figures["bcc_errors"] or figures["naks_received"] or figures["bad_telegrams"]:
        problems.append(
            f"{figures['bcc_errors']} BCC errors, {figures['naks_received']} NAKs, "
            f"{figures['bad_telegrams']} unreadable telegrams: check baud rate, parity "
            "and the cable's screen"
        )
    head = f"{len(seen)} telegrams ({', '.join(figures['verbs']) or 'none'})"
    ok = not problems
    summary = f"{head}: link ready" if ok else f"{head}: not ready — {problems[0]}"
    return {"kind": "3964r", "ready": ok, "summary": summary, "problems": problems, **figures}
