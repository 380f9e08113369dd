"""The checks across sections of a typed cell configuration: each a (key path, text)."""

from __future__ import annotations

from collections.abc import Callable

from vsd.config.combination import parse_combination
from vsd.config.models import DOFS, PAIR_METHODS, CellConfig, control_mode
from vsd.control.stability import loop_timing
from vsd.evaluation.registry import EVALUATIONS, FOR_KIND, EvaluationConfigError, evaluator

Problem = tuple[tuple[str | int, ...], str]
# over 3964R the first stop of a DOF is 1.25 half ranges out (approached from one side)
STOP_AND_GO_REACH = 1.25
KR_C2_CYCLE = 0.012  # s: a KR C2's Ethernet RSI XML runs in the IPO cycle, nothing faster


def cross_problems(config: CellConfig, unknown: frozenset[str] = frozenset()) -> list[Problem]:
    """Every check whose sections are all known (``unknown``: sections that were wrong in
    themselves and stand in as placeholders, and ``signals names``, ``control_signals
    names`` when an entry was left out: those are reported already)."""
    names = {"signals names", "control_signals names"}
    checks: list[tuple[set[str], Callable[[CellConfig], list[Problem]]]] = [
        ({"sensors", "signals"}, _signals),
        ({"signals", "control_signals", "signals names"}, _control_signals),
        ({"dofs"}, _dofs),
        ({"robot"}, _rsi_cycle),
        ({"robot", "positions"}, _position_input),
        ({"robot", "control"}, _control_mode),
        ({"robot", "control", "sensors", "signals"}, _async_gain),
        ({"robot", "dofs", "training", "control"}, _training_inside_envelope),
        ({"identification", "dofs", "signals", "control_signals", *names}, _deactivation),
    ]
    out = [p for needs, check in checks if not needs & unknown for p in check(config)]
    if config.positions and not {"positions", *names} & unknown:
        out += _positions(config, [c for needs, c in checks if not needs & unknown])
    return out


def _positions(
    config: CellConfig, checks: list[Callable[[CellConfig], list[Problem]]]
) -> list[Problem]:
    """Numbers given once, known control signals, and every check on each position's own
    configuration: a problem in a section the position sets is named under ``positions``,
    one the cell has already is reported once."""
    out: list[Problem] = []
    names = config.control_signal_names
    own = {p for check in checks for p in check(config)}
    seen: dict[int, str] = {}
    for name, position in (config.positions or {}).items():
        path = ("positions", name)
        if position.number in seen:
            out.append(((*path, "number"), f"{position.number} is {seen[position.number]}'s too"))
        seen.setdefault(position.number, name)
        unknown = [
            (
                (*path, "signals", i),
                f"{s!r} is not a control signal; control signals: " + ", ".join(names),
            )
            for i, s in enumerate(position.signals or ())
            if s not in names
        ]
        out += unknown
        if unknown:
            continue
        for where, text in (p for check in checks for p in check(config.for_position(name))):
            if (where, text) in own:
                continue
            if where and getattr(position, str(where[0]), None) is not None:
                out.append(((*path, *where), text))
            else:
                out.append((where, f"{text} (position {name})"))
    return out


def warnings(config: CellConfig) -> list[Problem]:
    used = {signal.sensor for signal in config.signals.values()}
    out: list[Problem] = [
        (("sensors", name), "no signal uses this sensor (its driver runs for nothing)")
        for name in config.sensors
        if name not in used
    ]
    # the learning skips async jobs (their samples are taken while the robot moves)
    if config.identification.learn.enabled and control_mode(config) == "async":
        out.append(
            (
                ("identification", "learn", "enabled"),
                "production learning uses sync jobs only and control is async (the default "
                "over RSI): it will learn nothing; set control.mode: sync to learn",
            )
        )
    return out


def _signals(config: CellConfig) -> list[Problem]:
    out: list[Problem] = []
    for name, signal in config.signals.items():
        path = ("signals", name)
        sensor = config.sensors.get(signal.sensor)
        suited: list[str] = list(FOR_KIND[sensor.kind]) if sensor else []  # type: ignore[call-overload]
        if sensor is None:
            out.append(((*path, "sensor"), f"{signal.sensor!r} is not a configured sensor"))
        elif signal.evaluation in EVALUATIONS and signal.evaluation not in suited:
            out.append(
                (
                    (*path, "evaluation"),
                    f"{signal.evaluation!r} does not fit a {sensor.kind} sensor; "
                    f"use one of {', '.join(suited)}",
                )
            )
        try:
            evaluator(signal.evaluation, **signal.params)
        except EvaluationConfigError as exc:
            out.append(((*path, "evaluation"), str(exc)))
    return out


def _control_signals(config: CellConfig) -> list[Problem]:
    out: list[Problem] = []
    for name, expression in (config.control_signals or {}).items():
        try:
            parse_combination(expression, list(config.signals))
        except ValueError as exc:
            out.append((("control_signals", name), str(exc)))
    return out


def _rsi_cycle(config: CellConfig) -> list[Problem]:
    """RSI over TCP is the KR C2's Ethernet RSI XML: it runs in the IPO cycle only."""
    rsi = config.robot.rsi
    if config.robot.link != "rsi" or rsi is None or rsi.transport != "tcp":
        return []
    if rsi.cycle == KR_C2_CYCLE:
        return []
    return [
        (
            ("robot", "rsi", "cycle"),
            f"{rsi.cycle:g} s: a KR C2 (transport: tcp) runs RSI at {KR_C2_CYCLE:g} s (IPO) "
            "only; 0.004 needs a KR C4/C5 (transport: udp)",
        )
    ]


def _position_input(config: CellConfig) -> list[Problem]:
    """The position goes with the job in the same <Tech> element (one SEND channel)."""
    rsi = config.robot.rsi
    if config.robot.link != "rsi" or rsi is None or not config.positions:
        return []
    job, position = rsi.job_input, rsi.position_input
    if position == job:
        return [(("robot", "rsi", "position_input"), f"{position} is the job_input too")]
    if position[:7] != job[:7]:
        return [
            (
                ("robot", "rsi", "position_input"),
                f"{position} is not in {job[:7]} (job_input {job}): use {job[:7]}<1-10>",
            )
        ]
    return []


def _control_mode(config: CellConfig) -> list[Problem]:
    """Async control streams a target every cycle: 3964R (stop and go) cannot."""
    if config.robot.streams_targets or config.control.mode != "async":
        return []
    return [
        (
            ("control", "mode"),
            "async needs a real-time link (robot.link: rsi); 3964R is stop and go: use sync",
        )
    ]


def _async_gain(config: CellConfig) -> list[Problem]:
    """A gain the delay analysis says oscillates in async (see vsd.control.stability)."""
    rsi = config.robot.rsi
    if config.robot.link != "rsi" or rsi is None or config.control.mode == "sync":
        return []
    rates = {}
    for signal in config.signals.values():
        rate = getattr(config.sensors.get(signal.sensor), "rate", None)
        if rate:
            rates[signal.sensor] = float(rate)
    if not rates:
        return []
    delays = {name: signal.delay for name, signal in config.signals.items()}
    timing = loop_timing(rates, delays, rsi.cycle)
    limit = timing.limit()
    schedule = config.control.gain_schedule
    gain = config.control.gain if schedule is None else max(schedule.near, schedule.far)
    if gain < limit:
        return []
    key = "gain" if schedule is None else "gain_schedule"
    return [
        (
            ("control", key),
            f"{gain:g} oscillates in async: {timing.pace} sets the pace "
            f"({timing.period:g} s a sample) and the data are {timing.delay_samples} samples "
            f"old when decided on, which allows Kp < {limit:.2f}; choose less or mode: sync",
        )
    ]


def _dofs(config: CellConfig) -> list[Problem]:
    out: list[Problem] = []
    for key in ("train", "control"):
        chosen = getattr(config.dofs, key) or ()
        twice = sorted({d for d in chosen if chosen.count(d) > 1})
        if twice:
            out.append((("dofs", key), f"{', '.join(twice)} given twice"))
    untrained = set(config.dofs.controlled) - set(config.dofs.train)
    if untrained:
        out.append((("dofs", "control"), f"{', '.join(sorted(untrained))} not trained"))
    return out


def _training_inside_envelope(config: CellConfig) -> list[Problem]:
    """No training move may leave the envelope the link enforces."""
    out: list[Problem] = []
    envelope = config.control.limits("envelope")
    reach = STOP_AND_GO_REACH if config.robot.link == "3964r" else 1.0
    for dof in config.dofs.train:
        half = config.training.half_range(dof)
        limit = envelope[DOFS.index(dof)]
        if half * reach > limit:
            path = ("training", "range", dof) if dof in config.training.range else ("dofs", "train")
            how = f" (1.25 × {half:g} over 3964R: the approach point)" if reach > 1 else ""
            out.append(
                (
                    path,
                    f"training {dof} moves {half * reach:g} from the working point{how}, outside "
                    f"control.envelope {dof} = {limit:g}; make the range smaller or the envelope "
                    "larger",
                )
            )
    return out


def _deactivation(config: CellConfig) -> list[Problem]:
    """Thesis 4.5: control signals for all DOFs, a control signal for one DOF, DOFs."""
    settings = config.identification
    names, trained = config.control_signal_names, config.dofs.train
    out: list[Problem] = []
    path = ("identification",)
    for i, name in enumerate(settings.disable_signals):
        if name not in names:
            out.append(
                (
                    (*path, "disable_signals", i),
                    f"{name!r} is not a control signal; control signals: {', '.join(names)}",
                )
            )
    if names and set(names) <= set(settings.disable_signals):
        out.append(((*path, "disable_signals"), "every control signal is disabled"))
    for i, pair in enumerate(settings.disable):
        signal, _, dof = pair.rpartition(":")
        where = (*path, "disable", i)
        if not signal or dof not in DOFS:
            out.append((where, f"{pair!r} is not signal:DOF (e.g. edge:Y)"))
        elif signal not in names:
            out.append(
                (where, f"{signal!r} is not a control signal; control signals: {', '.join(names)}")
            )
        elif dof not in trained:
            out.append((where, f"{dof} is not a trained DOF ({', '.join(trained)})"))
        elif settings.method not in PAIR_METHODS:
            out.append(
                (
                    where,
                    f"method {settings.method} cannot leave a signal out for one DOF: the "
                    "inversion of F cannot be split per DOF (thesis 4.5.2); use direct, ridge "
                    "or lasso, or disable_signals for all DOFs",
                )
            )
    for i, dof in enumerate(settings.disable_dofs):
        if dof not in trained:
            out.append(((*path, "disable_dofs", i), f"{dof} is not a trained DOF"))
    controlled = set(config.dofs.controlled) & set(settings.disable_dofs)
    if controlled:
        out.append(
            (
                (*path, "disable_dofs"),
                f"{', '.join(sorted(controlled))} disabled but controlled (dofs.control)",
            )
        )
    return out
