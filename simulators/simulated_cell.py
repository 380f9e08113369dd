"""``vsd simulate``: the simulated hardware in its own process, the cell daemon on
``etc/cell-simulated.yaml`` (with the hardware's pty paths and ports filled in), and the
robot program: train once, then one correction job per production part, each part placed
off nominal by a random offset. Over RSI the program is the job handshake played through
the robot stand-in; over 3964R it is the KRL program stand-in on the serial line.

The daemon sees nothing the real cell would not: telegrams, serial bytes, TCP frames.
The ground truth (the true remaining error) comes from the hardware process.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

import vsd
from simulators.cell_hardware import HardwareSettings, SimulatedHardware
from simulators.control_summary import control_summary
from vsd.commissioning.export import export, program_name
from vsd.config import CellConfig, load_config
from vsd.daemon import rsi_jobs
from vsd.daemon.cell import CellDaemon
from vsd.ops.metrics import Metrics

# shipped in the package (etc/cell-simulated.yaml links here), so an installed vsd has it
CONFIG = Path(vsd.__file__).resolve().parent / "data" / "cell-simulated.yaml"
# `vsd simulate --scenario NAME`: the same hardware, another cell file
SCENARIOS = {
    "default": CONFIG,
    "six-dof": CONFIG.with_name("cell-simulated-six-dof.yaml"),
    "sensor-swap": CONFIG,  # the production differs: simulators.sensor_swap
    "new-sensor": CONFIG,  # simulators/new_sensor.py: a laser changes, J learns it
    "positions": CONFIG.with_name("cell-simulated-positions.yaml"),
}
DOFS = ("X", "Y", "Z", "A", "B", "C")
# the part's correction points by position number: where the tool stands from the first
# one, in the part's frame (mm): at the second the lasers, the stripe sensor and the side
# walls are seen 20 mm further along y, and the camera sees the hole off centre
POINTS = {1: (0.0, 0.0, 0.0), 2: (0.0, -20.0, 0.0)}


LINKS = ("rsi-udp", "rsi-tcp", "3964r")
# quick 3964R timers for a pty (the Siemens defaults are for slow serial lines)
FAST_3964R = dict(zvz=0.05, qvz=0.3, block_wait=0.6)
ROBOT_3964R = {"priority": "high", "alternating": True, **FAST_3964R}  # the KRL side's engine
KRC2_CYCLE = 0.012  # s: a KR C2 runs RSI over TCP in its IPO cycle only


def link_hardware(sim: Simulation) -> HardwareSettings:
    """The hardware for the simulation's link: over RSI TCP the simulated KR C2 sends at
    its real 12 ms (the cell file says the same, see ``cell_config``)."""
    settings = sim.hardware or HardwareSettings(seed=sim.seed)
    if sim.link == "rsi-tcp":
        return replace(settings, cycle=KRC2_CYCLE)
    return settings


@dataclass
class Simulation:
    cycles: int = 3
    seed: int = 0
    link: str = "rsi-udp"
    offset: float = 1.0  # mm: production parts lie within ± this
    rotation: float = 0.3  # degrees: … and are turned by up to ± this about A, B, C
    retrain: bool = True  # False: use the stored model when there is one
    overrides: dict = field(default_factory=dict)  # {section: {key: value}} over the YAML
    storage: Path = field(default_factory=lambda: Path("vsd-simulated"))
    config: Path = CONFIG
    hardware: HardwareSettings | None = None
    control_mode: str | None = None  # sync or async over the YAML's control.mode
    scenario: str = "default"  # sensor-swap: its own production (simulators.sensor_swap)


def cell_config(
    template: Path,
    ports: dict,
    storage: Path,
    link: str,
    serial=None,
    overrides=None,
    rsi_port: int | None = None,
) -> CellConfig:
    """The template with the simulated hardware's addresses, written next to the results
    (so a person can look at what ran) and loaded through the normal validation."""
    data = yaml.safe_load(template.read_text())
    if rsi_port is not None:
        data["robot"]["rsi"]["port"] = rsi_port
    for section, values in (overrides or {}).items():
        data.setdefault(section, {}).update(values)
    for name, path in ports["lasers"].items():
        data["sensors"][name]["url"] = path
    control, data_port = ports["stripe"]
    data["sensors"]["stripe"].update(control_port=control, data_port=data_port)
    if "camera" in data["sensors"] and "camera" in ports:
        host, port = ports["camera"]
        data["sensors"]["camera"].update(host=host, port=port)
    if link == "3964r":
        data["robot"] = {"link": "3964r", "serial": {"port": serial, **FAST_3964R}}
    else:
        data["robot"]["rsi"]["transport"] = link.removeprefix("rsi-")
        if link == "rsi-tcp":
            data["robot"]["rsi"]["cycle"] = KRC2_CYCLE
    data["storage"]["directory"] = str(storage)
    storage.mkdir(parents=True, exist_ok=True)
    path = storage / "cell.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return load_config(path)


def install_robot_files(config: CellConfig, storage: Path) -> list | None:
    """What ``vsd export-robot-config`` writes for this cell, into ``storage/robot-files``;
    over RSI the arguments of the hardware's ``start_rsi`` that set the simulated controller
    up from that Ethernet XML (None over 3964R)."""
    files = storage / "robot-files"
    export(config, str(storage / "cell.yaml"), files)
    rsi = config.robot.rsi
    if config.robot.link != "rsi" or rsi is None:
        return None
    ethernet = files / f"{program_name(config.cell.name)}.xml"
    job = rsi.job_input.removeprefix("Tech.")  # the <Tech> attribute the program writes
    position = rsi.position_input.removeprefix("Tech.")
    return [rsi.transport, rsi.port, rsi.mode, str(ethernet), job, position]


class SimulationError(RuntimeError):
    """The simulated run cannot go on (a training refused, the robot gave up): one line."""


# a training's moves take well under a minute; a job stuck longer fails with a reason,
# before a test's 300 s limit would end it without one
TRAINING_WAIT = 200.0


# s between two jobs with RSI off: the exported program's RSI_OFF, PTP VSD_NOMINAL (from a
# corrected pose a few mm away) and RSI_ON — shorter than the robot's Timeout, so only the
# job's Stop before it tells the daemon that the session ended
RSI_OFF = 0.2


class RsiProgram:
    """The KRL side of the RSI job handshake, played through the robot stand-in."""

    def __init__(self, hardware: SimulatedHardware, daemon: CellDaemon):
        self.hw, self.daemon = hardware, daemon
        self.movecorr_ended: list[bool] = []  # per job: the daemon's Stop arrived
        self.jobs_run = 0  # the first job follows the program's first RSI_ON (``start``)

    async def start(self) -> None:
        """Install what ``vsd export-robot-config`` writes for this cell on the simulated
        controller (its Ethernet XML sets up the robot's side), then reach RSI_ON."""
        config = self.daemon.config.with_rsi_port(self.daemon.robot.port)  # bound (may be 0)
        await self.hw.acall("start_rsi", *install_robot_files(config, self.daemon.storage))
        await wait_until(lambda: self.daemon.robot.linked, 10, "the robot did not link")

    async def train(self, position: int = 0) -> dict:
        return await self.run_job(1, TRAINING_WAIT, position)

    async def correct(self, position: int = 0) -> dict:
        return await self.run_job(2, self.daemon.config.control.timeout + 10, position)

    async def reteach(self, position: int = 0) -> dict:
        return await self.run_job(3, 120, position)

    async def run_job(self, code: int, timeout: float, position: int = 0) -> dict:
        done = len(self.daemon.results)
        if self.jobs_run:  # the program's RSI_OFF after the last job, PTP VSD_NOMINAL, RSI_ON
            await self.hw.acall("rsi_off_on", RSI_OFF)
            await asyncio.sleep(RSI_OFF)
            await wait_until(lambda: self.daemon.robot.silent_for() < 0.1, 10, "RSI back on")
        self.jobs_run += 1
        await self.hw.acall("position", position)  # the program's second job parameter
        await self.hw.acall("job", code)
        deadline = time.monotonic() + timeout
        stops = (await self.hw.acall("robot_status"))["movecorr_stops"]
        while not (await self._status()) & (rsi_jobs.DONE | rsi_jobs.FAILED):
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {code}: no DONE or FAILED within {timeout:g} s")
            if (await self.hw.acall("robot_status"))["broke_off"]:
                raise SimulationError(f"job {code}: the robot stopped RSI (its Timeout ran out)")
            await asyncio.sleep(0.02)
        # like the exported KRL program: RSI_MOVECORR ends on the daemon's Stop (KR C4)
        ended = (await self.hw.acall("robot_status"))["movecorr_stops"] > stops
        self.movecorr_ended.append(ended)
        await self.hw.acall("job", 0)
        while (await self._status()) & (rsi_jobs.DONE | rsi_jobs.FAILED):
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {code}: DONE or FAILED was not cleared")
            await asyncio.sleep(0.02)
        if len(self.daemon.results) > done:
            return self.daemon.results[-1]
        return {"ok": False, "converged": False, "reason": "refused"}

    async def _status(self) -> int:
        return (await self.hw.acall("robot_status"))["status"] or 0

    async def link_summary(self) -> dict:
        state = self.daemon.robot.state()
        latencies = self.daemon.robot.link.latencies()
        robot = await self.hw.acall("robot_status")
        return {
            "kind": self.daemon.link_kind,
            "telegrams": state.counters["telegrams"],
            "late": robot["late"],  # the daemon's replies that reached the robot late
            "late_episodes": robot["late_episodes"],
            # cycles the simulated controller itself got wrong (it shares this machine)
            "robot_missed_cycles": robot["own_missed"],
            "realtime": state.realtime,  # the link process runs at real-time priority
            "reply_latency_p99_s": float(np.percentile(latencies, 99)) if len(latencies) else None,
            "robot_config": robot["configured_by"],
            "jobs": len(self.movecorr_ended),
            "jobs_ended_by_stop": sum(self.movecorr_ended),
        }


class KrlProgram:
    """The KRL program over 3964R: each run trains when the cell has no model, then
    corrects one part; the daemon answers what it asks."""

    def __init__(self, hardware: SimulatedHardware, daemon: CellDaemon):
        self.hw, self.daemon = hardware, daemon

    async def start(self) -> None:
        pass

    async def _run(self, timeout: float, reteach: bool = False) -> dict:
        done = len(self.daemon.results)
        await self.hw.acall("run_program", reteach)
        deadline = time.monotonic() + timeout
        while (program := await self.hw.acall("program"))["running"]:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the robot program did not end within {timeout:g} s")
            await asyncio.sleep(0.05)
        return program, self.daemon.results[done:]

    async def train(self, position: int = 0) -> dict:
        await self.hw.acall("position", position)  # named in every TRAIN and CORR
        if self.daemon.model is not None:  # the program trains then only when asked
            self.daemon.request("train")  # as `vsd ctl train` does
        program, results = await self._run(TRAINING_WAIT)
        trained = [r for r in results if r.get("job") == "train"]
        if trained:
            return trained[0]
        reason = results[0]["reason"] if results else program["outcome"]
        return {"ok": False, "converged": False, "reason": reason}

    async def correct(self, position: int = 0) -> dict:
        await self.hw.acall("position", position)
        program, results = await self._run(self.daemon.config.control.timeout + 30)
        if results:
            return results[-1]
        return {"ok": False, "converged": False, "reason": f"robot program {program['outcome']}"}

    async def reteach(self) -> dict:
        """A run that asks NOMINAL first (VSD_RETEACH), then corrects the part it stands at."""
        program, results = await self._run(120, reteach=True)
        retaught = [r for r in results if r.get("job") == "nominal"]
        if retaught:
            return retaught[0]
        return {"ok": False, "reason": f"robot program {program['outcome']}"}

    async def link_summary(self) -> dict:
        link = self.daemon.serial_link
        return {
            "kind": "3964r",
            "telegrams": link.engine.counters.blocks_received,
            "late": 0,
            "late_episodes": 0,
            "robot_missed_cycles": 0,
            "reply_latency_p99_s": None,
        }


def stream_report(sent: dict, drivers) -> str:
    """What each sensor sent against what the daemon got, with its connection's troubles:
    a refused training says whether values were lost on the way (a second reader on a
    laser's line takes its share) or a connection flapped, or whether the trace had them all."""
    parts = []
    for driver in drivers:
        c = driver.counters
        part = f"{driver.name} {c.samples}/{sent.get(driver.name, '?')}"
        troubles = [f"{v} {k}" for k, v in c.failures.items()]
        if c.framing_errors:
            troubles.append(f"{c.framing_errors} framing errors")
        if c.last_error:
            troubles.append(f"last: {c.last_error}")
        parts.append(part + (f" ({', '.join(troubles)})" if troubles else ""))
    return "sensors got/sent: " + ", ".join(parts)


async def wait_until(check, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} within {timeout:g} s")
        await asyncio.sleep(0.02)


async def run(sim: Simulation, say=print, scenario=None) -> dict:
    """The whole simulated run; ``scenario(hardware, daemon, program)`` replaces the
    production cycles (tests: a sensor killed, the link lost …)."""
    if sim.link not in LINKS:
        raise ValueError(f"link is one of {', '.join(LINKS)}, not {sim.link!r}")
    rng = np.random.default_rng(sim.seed)
    hardware_settings = link_hardware(sim)
    with SimulatedHardware(hardware_settings) as hardware:
        serial = None
        if sim.link == "3964r":
            serial = hardware.call("open_krl", ROBOT_3964R)
        overrides = dict(sim.overrides)
        if sim.control_mode is not None:
            overrides["control"] = {**overrides.get("control", {}), "mode": sim.control_mode}
        config = cell_config(sim.config, hardware.ports, sim.storage, sim.link, serial, overrides)
        daemon = CellDaemon(config, say=say, rsi_port=0, metrics=Metrics)
        async with daemon:
            program = (KrlProgram if serial else RsiProgram)(hardware, daemon)
            await program.start()
            await wait_until(
                lambda: not daemon.hub.latest(time.monotonic(), 0.2)[2], 10, "sensors silent"
            )
            points = _points(config)
            started = time.monotonic()
            trainings = []
            for name, number in points:
                daemon.runner.select(name=name)
                if sim.retrain or daemon.model is None:
                    await _go_to(hardware, config, number, teach=True)
                    trained = await program.train(number)
                    if not trained["ok"]:
                        streams = stream_report(await hardware.acall("streams"), daemon.drivers)
                        raise SimulationError(
                            f"training {name} failed: {trained['reason']}; {streams}"
                        )
                else:
                    trained = {"samples": 0, "identification": dict(daemon.model.quality)}
                trainings.append(trained)
            trained = trainings[0]
            samples = sum(t["samples"] for t in trainings)
            training = {"samples": samples, "duration_s": time.monotonic() - started}
            if scenario is not None:
                return await scenario(hardware, daemon, program)
            production = Production(sim, hardware, program, config, rng, say, points)
            if sim.scenario == "sensor-swap":
                from simulators.sensor_swap import swap_and_reteach

                extra = await swap_and_reteach(production)
            else:
                extra = {}
                await production.cycles(sim.cycles)
            link = await program.link_summary()
    jobs = [r["job"] for r in daemon.results if r.get("ok")]
    return {
        "control": control_summary(config),
        "training": training,
        "identification": {k: v for k, v in trained["identification"].items() if k != "notes"},
        "cycles": production.done,
        "link": link,
        "trainings": jobs.count("train"),
        "reteaches": jobs.count("nominal"),
        "positions": list(config.position_names),
        **extra,
    }


@dataclass
class Production:
    """Production cycles: each part placed off nominal at random, corrected, judged by the
    simulator's truth."""

    sim: Simulation
    hardware: SimulatedHardware
    program: RsiProgram | KrlProgram
    config: CellConfig
    rng: np.random.Generator
    say: object
    points: list[tuple[str, int]]  # (name, number the robot sends) of each correction point
    done: list = field(default_factory=list)  # every cycle's figures

    async def cycles(self, count: int) -> list:
        """``count`` parts, each corrected at every correction point (position)."""
        sim, hardware, config, say = self.sim, self.hardware, self.config, self.say
        for _ in range(count):
            for name, number in self.points:
                columns = [DOFS.index(d) for d in config.for_position(name).dofs.controlled]
                offset = np.zeros(6)
                limit = np.where(np.arange(6) < 3, sim.offset, sim.rotation)[columns]
                offset[columns] = self.rng.uniform(-limit, limit)
                await _go_to(hardware, config, number)
                await hardware.acall("place", offset.tolist(), {})
                result = await self.program.correct(number)
                truth = np.array(await hardware.acall("truth"))[columns]
                self.done.append({**_cycle(offset[columns], result, truth), "position": name})
                say(  # type: ignore[operator]
                    f"  cycle{' at ' + name if config.positions else ''}: {result['reason']} "
                    f"after {result.get('steps', 0)} steps, true error "
                    f"{np.round(truth, 4).tolist()} mm"
                )
        return self.done[-count * len(self.points) :] if count else []


def _points(config: CellConfig) -> list[tuple[str, int]]:
    """(name, number the robot sends) of each position; 0: a cell without positions."""
    if not config.positions:
        return [(name, 0) for name in config.position_names]
    return [(name, p.number) for name, p in config.positions.items()]


async def _go_to(
    hardware: SimulatedHardware, config: CellConfig, number: int, teach: bool = False
) -> None:
    """The robot goes to that correction point of the part (cells with positions);
    ``teach``: it is trained from there."""
    if config.positions:
        await hardware.acall("point", POINTS.get(number, POINTS[1]), teach)


def _cycle(offset, result: dict, truth) -> dict:
    return {
        "offset": offset.tolist(),
        "converged": bool(result.get("converged")),
        "control_time_s": result.get("control_time_s", result.get("duration_s")),
        "steps": result.get("steps", 0),
        "final_error": truth.tolist(),
        "reason": result["reason"],
        # a converged job was confirmed by one more clean measurement; unclean ones (taken
        # across a stall, or with a backlog of sensor data) were taken again
        "verified": bool(result.get("verified", False)),
        "remeasured": int(result.get("remeasured", 0)),
        "verify_failed": int(result.get("verify_failed", 0)),
    }
