"""The daemon's Prometheus metrics: what a cell engineer graphs and alerts on.

Counters and gauges are read from the daemon at scrape time (a collector: nothing to keep
in step); histograms are observed as things happen (control jobs) or from the link
process's latency ring (a sampler task). One registry per daemon, served over HTTP on the
configured address (localhost by default). SI base units: seconds, metres.
"""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
from prometheus_client import CollectorRegistry, Histogram, start_http_server
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, InfoMetricFamily

from vsd import __version__
from vsd.cell.states import STATES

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
    """Everything that is already counted somewhere, read when Prometheus scrapes."""

    def __init__(self, daemon):
        self.daemon = daemon

    def describe(self):
        return []  # collected on demand; no fixed description (the sensors come from YAML)

    def collect(self):
        d = self.daemon
        yield InfoMetricFamily("vsd_build", "vsd version", value={"version": __version__})
        state = _gauge("vsd_cell_state", "1 for the state the cell is in", ["state"])
        for name in STATES:
            state.add_metric([name], 1.0 if d.states.state == name else 0.0)
        yield state
        transitions = _counter(
            "vsd_state_transitions", "cell state transitions", ["source", "trigger", "target"]
        )
        for (source, trigger, target), count in sorted(d.transitions.items()):
            transitions.add_metric([source, trigger, target], count)
        yield transitions
        jobs = _counter("vsd_jobs", "finished jobs by kind and result", ["job", "result"])
        for (job, result), count in sorted(d.job_counts.items()):
            jobs.add_metric([job, result], count)
        yield jobs
        yield from self._model()
        yield from self._sensors()
        yield from self._signals()
        yield from self._link()
        reloads = _counter("vsd_config_reloads", "configuration reloads (SIGHUP)", ["result"])
        for result in ("applied", "refused"):
            reloads.add_metric([result], d.reloads.get(result, 0))
        yield reloads

    def _model(self):
        model = self.daemon.model
        version = _gauge("vsd_model_version", "version of the model in use (0: none)")
        version.add_metric([], model.version if model else 0)
        yield version
        unfit = _gauge(
            "vsd_model_unfit", "1: the stored model does not fit the configuration (train the cell)"
        )
        unfit.add_metric([], 1.0 if getattr(self.daemon, "model_problem", None) else 0.0)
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

    def _sensors(self):
        fields = {
            "samples": "samples received",
            "missing": "samples carrying a device error code",
            "framing_errors": "bytes or frames that did not parse",
            "reconnects": "reconnections",
            "lost": "frames the device counted but never arrived",
        }
        families = {
            key: _counter(f"vsd_sensor_{key}", doc, ["sensor"]) for key, doc in fields.items()
        }
        up = _gauge("vsd_sensor_health", "1 for the sensor's health state", ["sensor", "health"])
        rate = _gauge("vsd_sensor_expected_rate_hertz", "configured sample rate", ["sensor"])
        for driver in self.daemon.drivers:
            for key, family in families.items():
                family.add_metric([driver.name], getattr(driver.counters, key))
            for health in ("connecting", "streaming", "stale", "failed"):
                up.add_metric([driver.name, health], 1.0 if driver.health == health else 0.0)
            rate.add_metric([driver.name], driver.rate)
        # a camera's stream: frames complete or lost (skipped, leaderless, incomplete,
        # refused), packets resent, resend requests, malformed and foreign datagrams
        stream = _counter(
            "vsd_sensor_stream", "GigE Vision stream accounting by kind", ["sensor", "kind"]
        )
        for driver in self.daemon.drivers:
            for kind, value in getattr(driver, "stream_counts", dict)().items():
                stream.add_metric([driver.name, kind], value)
        yield from families.values()
        yield up
        yield rate
        if stream.samples:  # cameras only
            yield stream

    def _signals(self):
        hub = self.daemon.hub
        values = _counter("vsd_signal_values", "evaluated values per signal", ["signal"])
        missing = _counter("vsd_signal_missing", "evaluations without a value", ["signal"])
        delay = _gauge("vsd_signal_delay_seconds", "configured sample delay", ["signal"])
        for name in hub.names:
            ring = hub.rings[name]
            values.add_metric([name], ring.counters.values)
            missing.add_metric([name], ring.counters.missing)
            delay.add_metric([name], hub.delays[name])
        yield values
        yield missing
        yield delay

    def _link(self):
        d = self.daemon
        linked = _gauge("vsd_robot_link_up", "1 while the robot link is up")
        if d.robot is not None:
            state = d.robot.state() if d.robot.link.alive else None
            linked.add_metric([], 1.0 if state and state.link == "linked" else 0.0)
            yield linked
            restarts = _counter("vsd_rsi_link_restarts", "RSI link process restarts after it died")
            restarts.add_metric([], d.robot.restarts)
            yield restarts
            if state is None:
                return
            for key, doc in (
                ("telegrams", "RSI telegrams received"),
                ("replies", "RSI replies sent"),
                ("bad_telegrams", "RSI telegrams that did not parse"),
                ("unanswerable", "RSI telegrams without a readable IPOC"),
                ("missed_cycles", "RSI cycles without a telegram (IPOC gaps)"),
                ("links_lost", "RSI links lost (watchdog)"),
                ("refused_connections", "RSI connections refused (TCP)"),
                ("foreign_datagrams", "RSI datagrams from other senders than the robot's"),
                ("socket_errors", "RSI socket send, receive or accept failures"),
                ("framing_errors", "RSI TCP streams that did not frame"),
                ("ipoc_jumps", "RSI IPOC jumps"),
            ):
                family = _counter(f"vsd_rsi_{key}", doc)
                family.add_metric([], state.counters[key])
                yield family
            delay = _gauge("vsd_rsi_robot_delay", "the robot's Delay counter (its late replies)")
            delay.add_metric([], state.counters["robot_delay"])
            yield delay
            return
        link = d.serial_link
        linked.add_metric([], 1.0 if link is not None else 0.0)
        yield linked
        if link is None:
            return
        for field in dataclasses.fields(link.engine.counters):
            family = _counter(f"vsd_serial3964_{field.name}", f"3964R {field.name}")
            family.add_metric([], getattr(link.engine.counters, field.name))
            yield family
        for key, doc in (
            ("reopens", "3964R serial port opened again after it went away"),
            ("write_errors", "3964R writes to the serial port that failed"),
        ):
            family = _counter(f"vsd_serial3964_{key}", doc)
            family.add_metric([], getattr(link, key))
            yield family


class Metrics:
    """The registry, the histograms, and the HTTP endpoint of one daemon."""

    def __init__(self, daemon):
        self.daemon = daemon
        self.registry = CollectorRegistry(auto_describe=False)
        self.registry.register(DaemonCollector(daemon))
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

    async def sample_latencies(self, period: float = 1.0) -> None:
        """Move the link process's new reply latencies into the histogram, once a second."""
        robot = self.daemon.robot
        if robot is None:
            return
        while True:
            await asyncio.sleep(period)
            if not robot.link.alive:
                continue
            count = robot.link.state().counters["latency_count"]
            if count < self._latency_seen:  # a restarted link process counts from zero
                self._latency_seen = 0
            new = min(count - self._latency_seen, 65536)
            if new > 0:
                for value in np.asarray(robot.link.latencies())[-new:]:
                    self.latency.observe(float(value))
            self._latency_seen = count
