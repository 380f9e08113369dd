"""The simulated cell's hardware, in a process of its own: the physics cell, the KUKA
stand-in (RSI over UDP or TCP, or the KRL program over 3964R on a pty), five optoNCDT
lasers on ptys, a Gocator on loopback TCP and a GigE camera over the hole on loopback
UDP. The daemon talks to it only through those wire protocols, exactly as to a real cell;
the parent holds a ``SimulatedHardware`` handle for what only a simulation can do: place a
new part, kill a sensor, pause the robot, and tell the true remaining pose error (ground
truth).

Its own process keeps the 4 ms robot loop and the sensor streams off the daemon's GIL,
as real hardware is.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import signal
import threading
import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from drivers.sensor import SampleClock
from simulators.physics.example import HOME, example_cell
from simulators.physics.play import JointPlay, typical_joint_map
from simulators.physics.pose import Pose, pose_error
from simulators.physics.robot import RobotConfig

LASERS = ("dz1", "dz2", "dz3", "dx", "dy")
START_OF_RANGE = 40.0  # mm: the lasers' (their reading's zero is this far in front)
ROBOT_STANDS = 0.1  # s without a new robot cycle: its time stands still
STRIPE = dict(x_start=-20.0, x_step=0.05, width=800)


@dataclass(frozen=True)
class HardwareSettings:
    seed: int = 0
    cycle: float = 0.004
    play: float = 0.05  # mm per joint
    repeatability: float = 0.15  # mm (σ: the ± of a robot's data sheet, one σ here)
    noise: float = 0.5  # scales every sensor's nominal noise
    stripe_rate: float = 100.0  # Hz
    delay: float = 0.0  # s: every sensor's sample delay (its data is this old when sent)
    # the camera: a 160×120 Mono8 image rendered per frame (~5 ms CPU each), so a modest
    # rate keeps it affordable beside the robot loop on a shared 2-core machine
    camera_rate: float = 10.0  # Hz
    # the camera's timestamp latch (GigE Vision): off, a camera without one (stamped by the
    # arrivals of its frames alone)
    camera_latch: bool = True
    # the RSI stand-in in a process of its own (its cycle shares no GIL with the sensors)
    robot_process: bool = True


def robot_config(s: HardwareSettings) -> RobotConfig:
    """The physics robot of the simulated cell (the robot process builds the same)."""
    return RobotConfig(
        home=HOME,
        cycle=s.cycle,
        seed=s.seed,
        play=JointPlay([s.play] * 6, typical_joint_map()) if s.play else None,
        repeatability=(s.repeatability, s.repeatability / 100),
    )


def laser_ticks(newest: int, count: int, sensor_rate: float, rate: float, after: int) -> np.ndarray:
    """The physics ticks of a laser batch: ``count`` values streamed at ``rate``, 1/rate
    apart, ending at tick ``newest`` of the physics sensor (``sensor_rate``), none before
    ``after`` (the newest tick an earlier batch measured). The robot's clock on ours can
    slip back: it is a lower envelope over a second, and when a starved second leaves the
    window the robot's "now" moves back by that slip; a batch reaching back from there
    would measure again poses the robot had left (a finished move, sent after it stood).
    Its values repeat the newest pose sent instead."""
    back = np.rint(np.arange(count - 1, -1, -1) * sensor_rate / rate).astype(int)
    return np.maximum(newest - back, after)


class _Hardware:
    """Lives in the child process."""

    def __init__(self, settings: HardwareSettings):
        self.settings = s = settings
        robot = robot_config(s)
        # the physics camera exposes every robot cycle (only the frames sent are rendered):
        # a frame shows the part as it was when sent, not up to a frame period earlier
        self.cell = example_cell(
            robot=robot, seed=s.seed, noise=s.noise, delay=s.delay, camera_rate=1 / s.cycle
        )
        self.offset = np.zeros(6)
        self.gains: dict[str, tuple[float, float]] = {}  # laser: (factor, about), `rescale`
        self.robot_link = None
        self._stopping = threading.Event()
        self._clock: threading.Thread | None = None
        self._keeper: threading.Thread | None = None
        self.lasers = {}
        self._robot_clock = SampleClock(window=1.0)  # the robot's clock on ours
        self._robot_seen, self._robot_seen_at = -1.0, 0.0
        self._robot_asked = 0.0  # monotonic time of the last _robot_now
        from simulators.optoncdt import OptoNcdtSimulator

        for name in LASERS:
            sim = OptoNcdtSimulator(
                lambda t: None, batch=self._laser(name), start_of_range=START_OF_RANGE
            )
            self.lasers[name] = sim.__enter__()
        self.loop = asyncio.new_event_loop()
        self._loop_thread = threading.Thread(
            target=self.loop.run_forever, name="hw-loop", daemon=True
        )
        self._loop_thread.start()
        from simulators.gocator import GocatorSimulator

        self.stripe = GocatorSimulator(self._profile, rate=s.stripe_rate, **STRIPE)
        asyncio.run_coroutine_threadsafe(self.stripe.start(), self.loop).result(10)
        from simulators.gige_camera import GigECameraSimulator

        # a loop of its own: rendering a frame must not delay the Gocator's frames or the
        # camera's own GVCP answers behind it
        self.camera_loop = asyncio.new_event_loop()
        self._camera_thread = threading.Thread(
            target=self.camera_loop.run_forever, name="hw-camera", daemon=True
        )
        self._camera_thread.start()
        camera = self.cell.sensor("camera")
        self.camera = GigECameraSimulator(
            self._image,
            width=camera.width,
            height=camera.height,
            rate=s.camera_rate,
            latch=s.camera_latch,
        )
        asyncio.run_coroutine_threadsafe(self.camera.start(), self.camera_loop).result(10)

    def _laser(self, name: str):
        sensor = self.cell.sensor(name)
        sent = [-1]  # the newest tick measured so far

        def newest(due, rate: float):
            """The newest ``due()`` distances 1/rate apart (the streamed rate, not the
            physics sensor's: each value measured when the sensor would have), counted
            once the physics is ours."""
            with self.cell.lock:
                self._sync()
                count = due()
                if not count:
                    return np.empty(0)
                last = int(sensor.latest_tick(self._robot_now()))
                ticks = laser_ticks(last, count, sensor.rate, rate, sent[0])
                sent[0] = int(ticks[-1])
                ticks = ticks[ticks >= 0]
                if not len(ticks):  # nothing sampled yet (a sensor delay at start)
                    return np.full(count, np.nan)
                values = self.cell.measure(name, ticks).distance
            if name in self.gains:
                factor, about = self.gains[name]
                values = about + factor * (values - about)
            return np.concatenate([np.full(count - len(values), values[0]), values])

        return newest

    def _profile(self, _t: float):
        """The newest profile, and the monotonic time it was ready (its device timestamp:
        the call may wait long for the lock on a busy machine)."""
        sensor = self.cell.sensor("stripe")
        with self.cell.lock:
            self._sync()
            now = self._robot_now()
            tick = max(0, int(sensor.latest_tick(now)))
            ready = self._on_our_clock(float(sensor.timestamp(tick)), now)
            profile = self.cell.measure("stripe", [tick])
        return profile.x[0], profile.z[0], ready

    def _image(self, _t: float) -> tuple[np.ndarray, float]:
        """What the physics camera sees now: its newest exposure of the part, and the
        monotonic time it was ready (its device timestamp)."""
        sensor = self.cell.sensor("camera")
        with self.cell.lock:  # only the pose under the lock: the lasers' threads need it
            self._sync()
            now = self._robot_now()
            tick = max(0, int(sensor.latest_tick(now)))
            ready = self._on_our_clock(float(sensor.timestamp(tick)), now)
            poses = self.cell.robot.true_tool_poses_at(sensor.physical_time([tick]))
            part = self.cell.work_object
        # rendering (~5 ms) outside it; only this thread uses the camera's noise generator
        return sensor.measure(lambda _times: poses, part, [tick]).image[0], ready

    def ports(self) -> dict:
        return {
            "lasers": {name: sim.port for name, sim in self.lasers.items()},
            "stripe": (self.stripe.control_port, self.stripe.data_port),
            "camera": tuple(self.camera.address),
        }

    # commands from the parent ------------------------------------------------------------
    def start_rsi(
        self,
        transport: str,
        port: int,
        mode: str,
        ethernet_config=None,
        job_attribute="C11",
        position_attribute="C12",
    ) -> None:
        """The robot program reaches RSI_ON; with ``ethernet_config`` the controller is set
        up from that RSI Ethernet XML (address, port, elements, HOLDON), as a real one."""
        from simulators.rsi_robot import RobotLinkConfig, SimulatedRsiRobot

        if ethernet_config is not None:
            config = RobotLinkConfig.from_ethernet_config(
                ethernet_config,
                cycle=self.settings.cycle,
                mode=mode,
                job_attribute=job_attribute,
                position_attribute=position_attribute,
            )
        else:
            config = RobotLinkConfig(
                port=port, transport=transport, cycle=self.settings.cycle, mode=mode
            )
        if self.settings.robot_process:
            from simulators.robot_process import RobotProcess

            with self.cell.lock:
                self._sync()  # a restarted one continues where the last one left the robot
            # the interpreter's start takes a second or more: the sensors, which take the
            # lock to sample the robot, go on sending meanwhile (only the robot's state
            # handed to the child is taken under it)
            self.robot_link = RobotProcess(
                self.settings, config, self.cell.robot, lock=self.cell.lock
            )
            return
        self.robot_link = SimulatedRsiRobot(config, self.cell.robot, lock=self.cell.lock).start()

    def _sync(self) -> None:
        """The physics robot as the robot process last published it (under the cell lock)."""
        sync = getattr(self.robot_link, "sync_into", None)
        if sync is not None:
            sync(self.cell.robot)

    def _robot_now(self) -> float:
        """The robot's time now (under the cell lock, after ``_sync``), which the sensors
        sample at. The published time lags by however late the robot process published
        last (up to 15 ms on a busy machine): a sensor measuring "the newest published
        pose" would send data older than its delay says. The least lag of the last second
        ties the robot's clock to ours; a robot whose time stands (not started, stopped)
        is where it stands (a moment past its newest pose sees that pose)."""
        t, now = self.cell.robot.time, time.monotonic()
        self._robot_asked = now
        if t != self._robot_seen:
            self._robot_seen, self._robot_seen_at = t, now
            self._robot_clock.stamp(np.array([t]), now)
        offset = self._robot_clock.offset()
        if offset is None or now - self._robot_seen_at > ROBOT_STANDS:
            return t
        return max(t, now - offset)

    def _on_our_clock(self, robot_time: float, now: float) -> float:
        """A moment of the robot's clock on our monotonic one (``now``: ``_robot_now()``),
        never later than now (before the robot has run a sensor's delay, its first sample
        is "ready" in the future: a timestamp ahead of the send would stamp the device's
        axis early for a whole window)."""
        return self._robot_asked - max(0.0, now - robot_time)

    def open_krl(self, settings: dict) -> str:
        """The KRL program's serial line (a pty); ``run_program`` starts the program."""
        from drivers.serial3964.engine import Settings
        from simulators.krl_robot import KrlRobotSimulator

        self.robot_link = KrlRobotSimulator(
            robot=self.cell.robot, settings=Settings(**settings), lock=self.cell.lock, clocked=True
        )
        self._krl_started = False
        self._clock = threading.Thread(target=self._run_clock, name="robot-clock", daemon=True)
        self._clock.start()
        return self.robot_link.port

    def _run_clock(self) -> None:
        """Without RSI nobody steps the robot: its interpolation clock runs here, in real
        time, so moves take their time and the sensors see the robot standing."""
        import time

        period = self.settings.cycle
        deadline = time.monotonic()
        while not self._stopping.is_set():
            deadline += period
            with self.cell.lock:
                self.cell.robot.step()
            time.sleep(max(0.0, deadline - time.monotonic()))
            if deadline < time.monotonic() - 0.1:
                deadline = time.monotonic()

    def run_program(self, reteach: bool = False) -> None:
        """One run of the robot program (HELLO; TRAIN …; CORR …), in the background;
        ``reteach``: this run asks for a nominal re-teach first (NOMINAL …)."""
        self.robot_link.reteach = reteach
        if self._krl_started:
            self.robot_link.restart()
        else:
            self.robot_link.start()
            self._krl_started = True

    def program(self) -> dict:
        """The running or last program's state: is it running, how did it end."""
        r = self.robot_link
        return {"running": r.running, "outcome": r.program.outcome, "moves": r.program.moves}

    def rsi_off_on(self, seconds: float) -> None:
        """Between two jobs, as the exported KRL program: RSI_OFF, PTP VSD_NOMINAL, and RSI_ON
        ``seconds`` later (the robot stand-in sends nothing meanwhile)."""
        self.robot_link.rsi_off_on(max(1, round(seconds / self.settings.cycle)))

    def job(self, value: float) -> None:
        self.robot_link.job = float(value)

    def position(self, number: int) -> None:
        """The robot program's position for its next jobs (RSI: Tech.C12; 3964R: TRAIN/CORR)."""
        self.robot_link.position = int(number)

    def point(self, where, teach: bool = False) -> None:
        """The robot goes to another correction point of the part: the tool then stands
        ``where`` (X Y Z in mm, in the part's frame) from the first one. Simulated by placing
        the part's nominal the opposite way under the tool, which the sensors cannot tell
        from the robot's move (the robot's own pose, its play included, stays the same).
        ``teach``: the point is trained from here, so where the tool truly stands now is the
        point's nominal tool pose (``truth`` measures against it)."""
        with self.cell.lock:
            self._sync()
            first = self._first_part = getattr(self, "_first_part", self.cell.nominal_work_object)
            shift = Pose.from_xyzabc([-float(v) for v in where[:3]] + [0.0, 0.0, 0.0])
            moved = Pose(first.pose.position + shift.position, first.pose.rotation)
            self.cell.nominal_work_object = first.placed(moved)
            self.cell.place_work_object()
            self._point = tuple(float(v) for v in where)
            taught = getattr(self, "_taught", {})
            if teach:
                taught[self._point] = self.cell.robot.true.copy()
            self._taught = taught

    def robot_status(self) -> dict:
        r = self.robot_link
        if hasattr(r, "status_now"):  # the robot process: one question for all of it
            r = SimpleNamespace(**r.status_now(), config=r.config)
        return {
            "status": getattr(r, "status", None),
            "messages": list(getattr(r, "messages", [])[-5:]),
            "late": getattr(r, "late_replies", 0),  # the daemon's (judged at arrival)
            "late_episodes": getattr(r, "late_episodes", 0),
            "own_missed": getattr(r, "own_missed_cycles", 0),  # the stand-in's own
            "cycles": getattr(r, "cycles", 0),
            "broke_off": getattr(r, "broke_off", False),
            "movecorr_stops": getattr(r, "movecorr_stops", 0),
            "offset": list(getattr(r, "offset", [0.0] * 6)),  # this RSI session's correction
            "configured_by": getattr(getattr(r, "config", None), "configured_by", None),
        }

    def streams(self) -> dict:
        """Values sent so far per sensor (a stream that stopped shows here)."""
        sent = {name: sim.values_sent for name, sim in self.lasers.items()}
        return {**sent, "stripe": self.stripe.sent, "camera": self.camera.frames_sent}

    def place(self, offset, form: dict) -> None:
        """A new part: placed off nominal, maybe deformed; the robot approached it anew."""
        self.offset = np.asarray(offset, float)
        with self.cell.lock:
            self.cell.place_work_object(self.offset, **form)
            if hasattr(self.robot_link, "reposition"):  # the robot lives in its process
                self.robot_link.reposition()
                self._sync()
            else:
                self.cell.robot.reposition()

    def rescale(self, name: str, factor: float) -> float:
        """A laser re-adjusted (or replaced by another type): from now on it reports its
        changes ``factor`` times as large about what it reads with the tool where the point
        was taught over the nominal part — a change of sensitivity only, its nominal reading
        the same (scaled about what it read wherever the robot stood, it would also read an
        offset at nominal). The reference, returned."""
        sensor = self.cell.sensor(name)
        with self.cell.lock:
            self._sync()
            robot = self.cell.robot
            nominal = self._taught_tool_pose()
            last = int(sensor.latest_tick(robot.time))
            ticks = np.arange(max(0, last - 255), last + 1)
            at_nominal = lambda times: Pose.from_xyzabc_rows(np.tile(nominal, (len(times), 1)))  # noqa: E731
            about = float(
                np.mean(sensor.measure(at_nominal, self.cell.nominal_work_object, ticks).distance)
            )
        self.gains[name] = (float(factor), about)
        return about

    def _taught_tool_pose(self) -> np.ndarray:
        """Where the tool truly stood when the current point was taught (the first point,
        never taught from elsewhere: the home). Under the cell lock."""
        return getattr(self, "_taught", {}).get(getattr(self, "_point", None), self.cell.robot.home)

    def truth(self) -> list:
        """The true pose error of the tool against where the placed part wants it, in the
        part's frame as the tool should stand on it (mm along its axes; A B C in degrees)."""
        robot = self.cell.robot
        with self.cell.lock:
            self._sync()
            nominal = self._taught_tool_pose()
            return pose_error(robot.true, self.cell.wanted_tool_pose(nominal)).tolist()

    def swap_sensor(self, name: str, mount_offset, gain: float = 1.0) -> None:
        """A sensor replaced by a service engineer: the new one sits ``mount_offset`` (X Y Z
        mm, A B C degrees, in the old sensor's own frame: Z along its beam) off where the
        old one was, so its signals read another nominal (a turn also changes what it sees
        per DOF: its sensitivity); a laser of another type reads ``gain`` times as much per
        mm beyond its start of range."""
        from simulators.physics.pose import Pose

        sensor = self.cell.sensor(name)
        with self.cell.lock:
            sensor.mount = sensor.mount @ Pose.from_xyzabc(mount_offset)
            if name in self.lasers:
                self.gains[name] = (float(gain), START_OF_RANGE)

    def silence(self, name: str, seconds: float) -> None:
        """A sensor stops sending (cable pulled) for ``seconds`` (inf: for good)."""
        import time

        if name == "stripe":
            self.stripe.faults.silent_until = time.monotonic() + seconds
            return
        if name == "camera":
            self.camera.faults.silent_until = time.monotonic() + seconds
            return
        sim = self.lasers[name]
        sim.faults.silent_from = time.monotonic() - sim._start
        sim.faults.silent_for = seconds

    def keep_robot_program_running(self, rsi_args: list | None) -> None:
        """A commissioning bench: whenever the robot program has ended it runs again, once
        a second, as an operator would restart it — over RSI the stand-in reaches RSI_ON
        again after a break-off (``rsi_args`` as for ``start_rsi``), over 3964R the KRL
        program starts over."""
        self._keeper = threading.Thread(
            target=self._keep, args=(rsi_args,), name="robot-program", daemon=True
        )
        self._keeper.start()

    def _keep(self, rsi_args) -> None:
        while not self._stopping.wait(1.0):
            robot = self.robot_link
            if rsi_args is not None:
                if robot is None or robot.broke_off:
                    if robot is not None:
                        robot.stop()
                    self.start_rsi(*rsi_args)
            elif not robot.running:
                self.run_program()

    def line_faults(self, faults: dict, answer_timeout: float | None = None) -> None:
        """3964R: make the KRL robot's serial line bad (``LineFaults`` fields; {} for a good
        line again); ``answer_timeout``: how long its program waits for an answer."""
        from simulators.krl_robot import LineFaults

        self.robot_link.faults = LineFaults(**faults)
        if answer_timeout is not None:
            self.robot_link.answer_timeout = answer_timeout

    def pause_robot(self, cycles: int) -> None:
        from simulators.rsi_robot import Fault

        r = self.robot_link
        if hasattr(r, "pause"):
            r.pause(cycles)
            return
        r.config.faults.append(Fault("pause", r.cycles + 1, cycles))

    def close(self) -> None:
        self._stopping.set()
        if self._keeper is not None:
            self._keeper.join(5)
        if self._clock is not None:
            self._clock.join(5)
        if self.robot_link is not None:
            self.robot_link.stop()
        for sim in self.lasers.values():
            sim.__exit__(None, None, None)
        asyncio.run_coroutine_threadsafe(self.stripe.close(), self.loop).result(10)
        asyncio.run_coroutine_threadsafe(self.camera.close(), self.camera_loop).result(10)
        for loop, thread in (
            (self.loop, self._loop_thread),
            (self.camera_loop, self._camera_thread),
        ):
            loop.call_soon_threadsafe(loop.stop)
            thread.join(5)
            loop.close()


def _child(settings: HardwareSettings, conn) -> None:
    import sys

    # Ctrl-C reaches the whole process group; the parent ends this process itself
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by start()

    # many threads share this process's GIL: switch often, so the robot's 4 ms cycle never
    # waits long behind a sensor thread (the default 5 ms would stall it a cycle or more)
    sys.setswitchinterval(0.0005)
    hardware = _Hardware(settings)
    try:
        conn.send(("ready", hardware.ports()))
        while True:
            try:
                name, args = conn.recv()
            except EOFError:
                return
            if name == "close":
                conn.send(("ok", None))
                return
            try:
                conn.send(("ok", getattr(hardware, name)(*args)))
            except Exception as exc:
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        hardware.close()


class HardwareError(RuntimeError):
    pass


CALL_TIMEOUT = 60.0  # far above any command's time on a busy machine, below a test's limit


class SimulatedHardware:
    """The parent's handle. ``call`` blocks; ``acall`` runs it in an executor."""

    def __init__(self, settings: HardwareSettings | None = None):
        self.settings = settings or HardwareSettings()
        self.ports: dict = {}
        self._process = None
        self._conn = None
        self._lock = threading.Lock()
        self._broken = ""  # why calls fail for good ("" while it answers)

    def start(self, timeout: float = 30.0) -> SimulatedHardware:
        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=_child, args=(self.settings, child), name="vsd-sim-hardware", daemon=True
        )
        # SIGINT stays blocked in the child until it ignores it (a Ctrl-C while it starts)
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self._process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        child.close()
        if not self._conn.poll(timeout):
            self.close()
            raise HardwareError("the simulated hardware did not start")
        _, self.ports = self._conn.recv()
        return self

    def __enter__(self) -> SimulatedHardware:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def call(self, name: str, *args):
        """One command, answered within ``CALL_TIMEOUT`` s: a stalled or dead hardware
        process fails the caller with a reason instead of hanging it (the pipe is out of
        step afterwards, so the handle is broken from then on)."""
        with self._lock:
            if self._broken:
                raise HardwareError(f"{name}: {self._broken}")
            try:
                self._conn.send((name, args))
                if not self._conn.poll(CALL_TIMEOUT):
                    self._broken = f"the simulated hardware did not answer {name!r} in time"
                    raise HardwareError(f"{self._broken} ({CALL_TIMEOUT:g} s)")
                status, value = self._conn.recv()
            except (EOFError, OSError) as exc:
                code = None if self._process is None else self._process.exitcode
                self._broken = f"the simulated hardware process is gone (exit code {code})"
                raise HardwareError(f"{name}: {self._broken}") from exc
        if status != "ok":
            raise HardwareError(value)
        return value

    async def acall(self, name: str, *args):
        return await asyncio.get_running_loop().run_in_executor(None, self.call, name, *args)

    def close(self) -> None:
        if self._process is None:
            return
        if self._process.is_alive():
            with contextlib.suppress(OSError, EOFError, HardwareError):
                self.call("close")
        self._process.join(10)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(5)
        self._process = None
        self._conn.close()
