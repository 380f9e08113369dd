"""The daemon's Prometheus metrics: what a cell engineer graphs and alerts on.

Counters and gauges are read from a status snapshot the daemon publishes, taken at scrape
time (a collector: nothing to keep in step); histograms are observed as things happen
(control jobs) or from the link's latency ring (a sampler task). One registry per daemon,
served over HTTP on the configured address (localhost by default). SI base units: seconds, metres.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable

from prometheus_client import CollectorRegistry, Histogram, start_http_server
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, InfoMetricFamily

from vsd import __version__
from vsd.daemon.links.base import LinkStatus
from vsd.daemon.states import STATES
from vsd.daemon.status import CellStatus, SensorStatus, SignalStatus

# a production cycle: most take a second or less, a timeout is ten
CONTROL_BUCKETS = (0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0, 20.0)
# the remaining error at the end of a job, metres: the target is 10 µm
RESIDUAL_BUCKETS = (1e-6, 2e-6, 5e-6, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3)
# RSI reply latency at the socket: a 4 ms cycle, a good reply takes well under 1 ms
LATENCY_BUCKETS = (2.5e-5, 5e-5, 1e-4, 2e-4, 3e-4, 5e-4, 7.5e-4, 1e-3, 2e-3, 4e-3, 1.2e-2)
ROTATIONS = ("A", "B", "C")


def _counter(name, doc, labels=()):
    return CounterMetricFamily(name, doc, labels=list(labels))


def _gauge(name, doc, labels=()):
    return GaugeMetricFamily(name, doc, labels=list(labels))


class DaemonCollector:
    """Everything that is already counted somewhere, read from a fresh status snapshot
    (``snapshot()``: the daemon publishes one) when Prometheus scrapes."""

    def __init__(self, snapshot: Callable[[], CellStatus]):
        self.snapshot = snapshot

    def describe(self):
        return []  # collected on demand; no fixed description (the sensors come from YAML)

    def collect(self):
        status = self.snapshot()
        yield InfoMetricFamily("vsd_build", "vsd version", value={"version": __version__})
        state = _gauge("vsd_cell_state", "1 for the state the cell is in", ["state"])
        for name in STATES:
            state.add_metric([name], 1.0 if status.state == name else 0.0)
        yield state
        transitions = _counter(
            "vsd_state_transitions", "cell state transitions", ["source", "trigger", "target"]
        )
        for (source, trigger, target), count in sorted(status.transitions.items()):
            transitions.add_metric([source, trigger, target], count)
        yield transitions
        jobs = _counter("vsd_jobs", "finished jobs by kind and result", ["job", "result"])
        for (job, result), count in sorted(status.jobs.items()):
            jobs.add_metric([job, result], count)
        yield jobs
        yield from position_families(status)
        yield from model_families(status)
        yield from sensor_families(status.sensors)
        yield from signal_families(status.signals)
        yield from link_families(status.link)
        reloads = _counter("vsd_config_reloads", "configuration reloads (SIGHUP)", ["result"])
        for result in ("applied", "refused", "rolled_back"):
            reloads.add_metric([result], status.reloads.get(result, 0))
        yield reloads


def position_families(status: CellStatus):
    """Each position's jobs and model (a cell without positions: its one, ``default``)."""
    jobs = _counter(
        "vsd_position_jobs",
        "finished jobs by position, kind and result",
        ["position", "job", "result"],
    )
    version = _gauge(
        "vsd_position_model_version", "each position's model version (0: none)", ["position"]
    )
    for position in status.positions:
        for (job, result), count in sorted(position.jobs.items()):
            jobs.add_metric([position.name, job, result], count)
        version.add_metric([position.name], position.model.version if position.model else 0)
    yield jobs
    yield version
    unknown = _counter(
        "vsd_unknown_positions", "jobs refused: the robot named a position the cell does not have"
    )
    unknown.add_metric([], status.unknown_positions)
    yield unknown


def model_families(status: CellStatus):
    model = status.model
    version = _gauge("vsd_model_version", "version of the model in use (0: none)")
    version.add_metric([], model.version if model else 0)
    yield version
    unfit = _gauge(
        "vsd_model_unfit", "1: the stored model does not fit the configuration (train the cell)"
    )
    unfit.add_metric([], 1.0 if status.model_problem else 0.0)
    yield unfit
    if model is None:
        return
    cod = _gauge("vsd_model_cod", "coefficient of determination per DOF", ["dof"])
    for dof, value in zip(model.dofs, model.quality.get("cod", []), strict=False):
        cod.add_metric([dof], value)
    yield cod
    condition = _gauge("vsd_model_condition", "condition number κ of J")
    condition.add_metric([], model.quality.get("condition", float("nan")))
    yield condition


def sensor_families(sensors: Iterable[SensorStatus]):
    sensors = list(sensors)
    fields = {
        "samples": "samples received",
        "missing": "samples carrying a device error code",
        "framing_errors": "bytes or frames that did not parse",
        "reconnects": "reconnections",
        "lost": "frames the device counted but never arrived",
    }
    families = {key: _counter(f"vsd_sensor_{key}", doc, ["sensor"]) for key, doc in fields.items()}
    up = _gauge("vsd_sensor_health", "1 for the sensor's health state", ["sensor", "health"])
    rate = _gauge("vsd_sensor_expected_rate_hertz", "configured sample rate", ["sensor"])
    for sensor in sensors:
        for key, family in families.items():
            family.add_metric([sensor.name], sensor.counters[key])
        for health in ("connecting", "streaming", "stale", "failed"):
            up.add_metric([sensor.name, health], 1.0 if sensor.health == health else 0.0)
        rate.add_metric([sensor.name], sensor.rate)
    # a camera's stream: frames complete or lost (skipped, leaderless, incomplete,
    # refused), packets resent, resend requests, malformed and foreign datagrams
    stream = _counter(
        "vsd_sensor_stream", "GigE Vision stream accounting by kind", ["sensor", "kind"]
    )
    for sensor in sensors:
        for kind, value in sensor.stream.items():
            stream.add_metric([sensor.name, kind], value)
    yield from families.values()
    yield up
    yield rate
    if stream.samples:  # cameras only
        yield stream


def signal_families(signals: Iterable[SignalStatus]):
    values = _counter("vsd_signal_values", "evaluated values per signal", ["signal"])
    missing = _counter("vsd_signal_missing", "evaluations without a value", ["signal"])
    delay = _gauge("vsd_signal_delay_seconds", "configured sample delay", ["signal"])
    for signal in signals:
        values.add_metric([signal.name], signal.values)
        missing.add_metric([signal.name], signal.missing)
        delay.add_metric([signal.name], signal.delay)
    yield values
    yield missing
    yield delay


def link_families(link: LinkStatus):
    """The robot link's families, whichever kind it is (its counters name themselves)."""
    linked = _gauge("vsd_robot_link_up", "1 while the robot link is up")
    linked.add_metric([], 1.0 if link.up else 0.0)
    yield linked
    resting = _gauge(
        "vsd_robot_link_resting",
        "1 while the robot has RSI off between jobs after the job's Stop (expected, no fault)",
    )
    resting.add_metric([], 1.0 if link.resting else 0.0)
    yield resting
    restarts = _counter(
        "vsd_robot_link_restarts", "robot link process or port back after it died or went away"
    )
    restarts.add_metric([], link.restarts)
    yield restarts
    foreign = _counter("vsd_robot_link_foreign", "telegrams from other senders than the robot")
    foreign.add_metric([], link.foreign)
    yield foreign
    for number in link.counters:
        family = (_gauge if number.gauge else _counter)(f"vsd_{number.name}", number.doc)
        family.add_metric([], number.value)
        yield family


class Metrics:
    """The registry, the histograms, and the HTTP endpoint of one daemon."""

    def __init__(self, snapshot: Callable[[], CellStatus]):
        self.registry = CollectorRegistry(auto_describe=False)
        self.registry.register(DaemonCollector(snapshot))
        self.control_time = Histogram(
            "vsd_control_time_seconds",
            "duration of correction jobs",
            ["result"],
            buckets=CONTROL_BUCKETS,
            registry=self.registry,
        )
        self.residual = Histogram(
            "vsd_control_residual_meters",
            "largest estimated remaining translation error at the end of a correction job",
            buckets=RESIDUAL_BUCKETS,
            registry=self.registry,
        )
        self.latency = Histogram(
            "vsd_rsi_reply_latency_seconds",
            "RSI reply latency at the socket (receive to send)",
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self._latency_seen = 0
        self._server = None

    def serve(self, address: str) -> int:
        """Start the HTTP endpoint at ``host:port``; the port it got (0: any)."""
        host, _, port = address.rpartition(":")
        self._server, _thread = start_http_server(int(port), host or "127.0.0.1", self.registry)
        return self._server.server_address[1]

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def control_finished(self, result: dict, controlled: list) -> None:
        self.control_time.labels("converged" if result.get("ok") else "failed").observe(
            result.get("control_time_s", result.get("duration_s", 0.0))
        )
        error = result.get("estimated_error")
        if error:
            translations = [
                abs(e) for e, d in zip(error, controlled, strict=False) if d not in ROTATIONS
            ]
            if translations:
                self.residual.observe(max(translations) / 1000.0)  # mm → m

    async def sample_latencies(self, link, period: float = 1.0) -> None:
        """Move the link's new reply latencies into the histogram, once a second."""
        while True:
            await asyncio.sleep(period)
            for value in link.new_latencies():
                self.latency.observe(float(value))
