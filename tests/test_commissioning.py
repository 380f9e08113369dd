"""The commissioning kit: robot-side files that match the daemon, and the link test."""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.kuka_rsi.endpoint import EndpointConfig, RsiEndpoint
from drivers.kuka_rsi.telegram import CORRECTION_ELEMENTS, parse_robot_telegram
from drivers.serial3964.engine import Settings
from simulators.krl_robot import KrlRobotSimulator
from simulators.physics.robot import RobotConfig, SimulatedRobot
from simulators.rsi_robot import RobotLinkConfig, SimulatedRsiRobot
from tests.krl_check import krl_problems
from tests.realtime import FloorBeside
from tests.rsipi_peer import needs_rsipi, start_emulator, stop_emulator
from vsd.cli.main import main
from vsd.commissioning import rsi_files
from vsd.commissioning.export import program_name
from vsd.commissioning.link_test import RobotWatch, figures_line, rsi_verdict
from vsd.config import load_config
from vsd.daemon import rsi_jobs

CELL = """
cell: {{name: {name}}}
robot:
  link: rsi
  rsi:
    transport: {transport}
    host: 127.0.0.1
    port: {port}
    robot_address: 127.0.0.1
    cycle: {cycle}
    mode: {mode}
    element: {element}
    realtime_priority: {realtime_priority}
    job_input: {job_input}
sensors: {{laser: {{kind: optoncdt, url: /dev/null}}}}
signals: {{d: {{sensor: laser, evaluation: distance}}}}
dofs: {{train: [X, Y]}}
control: {{envelope: {{X: 3, Y: 3, Z: 3, A: 0.4, B: 0.4, C: 0.4}}, timeout: 12}}
"""


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _cell(tmp_path, name="door-left-3", port=49152, **rsi) -> Path:
    rsi = {"transport": "udp", "cycle": 0.004, "mode": "relative", "element": "RKorr",
           "job_input": "Tech.C11", "realtime_priority": "null", **rsi}  # fmt: skip
    path = tmp_path / f"{name}.yaml"
    path.write_text(CELL.format(name=name, port=port, **rsi))
    return path


def _export(tmp_path, **cell) -> tuple[dict, Path]:
    path = _cell(tmp_path, **cell)
    out = tmp_path / "robot"
    assert main(["export-robot-config", str(path), "--out", str(out)]) == 0
    return load_config(path), out


def _elements(root, section: str) -> list[dict]:
    return [dict(e.attrib) for e in root.find(f"{section}/ELEMENTS").findall("ELEMENT")]


def _telegram_from_send_list(send: list[dict], job: float, job_input="Tech.C11") -> bytes:
    """What a controller configured with this SEND list sends (RSI's wire names)."""
    parts = ['<Rob Type="KUKA">']
    for element in send:
        tag = element["TAG"].removeprefix("DEF_")
        if tag in ("RIst", "RSol"):
            parts.append(f'<{tag} X="1.5" Y="2.5" Z="3.5" A="0.1" B="0.2" C="0.3" />')
        elif tag == "AIPos":
            parts.append('<AIPos A1="1" A2="2" A3="3" A4="4" A5="5" A6="6" />')
        elif tag == "Delay":
            parts.append('<Delay D="3" />')
        elif tag.startswith("Tech.C"):
            n = tag[-1]
            wanted = job_input.removeprefix("Tech.")
            values = " ".join(
                f'C{n}{m}="{job if f"C{n}{m}" == wanted else 0.0}"' for m in range(1, 11)
            )
            parts.append(f"<Tech {values} />")
        else:
            raise AssertionError(f"the daemon does not know the SEND element {tag}")
    parts.append("<IPOC>4711</IPOC></Rob>")
    return "".join(parts).encode()


@pytest.mark.parametrize(
    ("mode", "element", "holdon"),
    [("relative", "RKorr", "0"), ("absolute", "RKorr", "1"), ("relative", "AKorr", "0")],
)
def test_the_kr_c4_ethernet_config_declares_exactly_what_the_daemon_speaks(
    tmp_path, mode, element, holdon
):
    config, out = _export(tmp_path, mode=mode, element=element, job_input="Tech.C23")
    program = program_name(config.cell.name)
    root = ET.parse(out / f"{program}.xml").getroot()
    assert root.findtext("CONFIG/IP_NUMBER") == "127.0.0.1"
    assert root.findtext("CONFIG/PORT") == "49152"
    assert root.findtext("CONFIG/SENTYPE") == "ImFree"
    assert root.findtext("CONFIG/ONLYSEND") == "FALSE"
    assert root.find("CONFIG/PROTOCOL") is None  # KR C4 RSI is UDP only

    # robot → daemon: a telegram built from the SEND list gives the daemon what it reads
    send = _elements(root, "SEND")
    assert all(e["INDX"] == "INTERNAL" for e in send)
    telegram = parse_robot_telegram(_telegram_from_send_list(send, 2.0, "Tech.C23"))
    assert telegram.pose("RIst") == (1.5, 2.5, 3.5, 0.1, 0.2, 0.3)
    assert telegram.delay == 3 and telegram.ipoc == 4711
    assert telegram.tech["Tech.C23"] == 2.0  # the job request, where the link looks for it
    assert "DEF_AIPos" in {e["TAG"] for e in send}  # the joint map is fitted for every element

    # daemon → robot: every element of a reply is declared, with the right type and HOLDON
    receive = {e["TAG"]: e for e in _elements(root, "RECEIVE")}
    endpoint = RsiEndpoint(
        EndpointConfig(mode=mode, element=element, stop_bits=rsi_jobs.DONE | rsi_jobs.FAILED)
    )
    endpoint.set_status(rsi_jobs.DONE, "vsd: done")
    reply = ET.fromstring(endpoint.on_telegram(_telegram_from_send_list(send, 2.0), 0.0).data)
    assert reply.get("Type") == root.findtext("CONFIG/SENTYPE")
    sent = {"DEF_EStr" if child.tag == "EStr" else child.tag for child in reply} - {"IPOC"}
    sent.remove(element)
    sent |= {f"{element}.{axis}" for axis in CORRECTION_ELEMENTS[element]}
    assert sent == set(receive)
    for axis in CORRECTION_ELEMENTS[element]:
        declared = receive[f"{element}.{axis}"]
        assert declared["TYPE"] == "DOUBLE" and declared["HOLDON"] == holdon
    assert receive["DiO"]["TYPE"] == "LONG" and receive["DiO"]["HOLDON"] == "1"
    assert receive["Stop"]["TYPE"] == "BOOL" and receive["Stop"]["HOLDON"] == "0"
    assert receive["DEF_EStr"]["TYPE"] == "STRING"
    indices = [int(e["INDX"]) for e in receive.values() if e["INDX"] != "INTERNAL"]
    assert sorted(indices) == list(range(1, len(indices) + 1))  # RSI channels, no gaps


def test_the_rsi_context_wires_the_channels_the_ethernet_config_declares(tmp_path):
    config, out = _export(tmp_path)
    program = program_name(config.cell.name)
    root = ET.parse(out / f"{program}.rsi.xml").getroot()
    objects = {o.get("ObjID"): o for o in root.findall("RSIObject")}
    params = {
        name: {p.get("Name"): p.get("ParamValue") for p in o.iter("Parameter")}
        for name, o in objects.items()
    }
    inputs = {
        name: [int(i.get("OutIdx")) for i in o.iter("Input") if i.get("OutObjID") == "ETHERNET1"]
        for name, o in objects.items()
    }
    assert params["ETHERNET1"]["ConfigFile"] == f"{program}.xml"
    assert params["ETHERNET1"]["Timeout"] == "100"
    ethernet = ET.parse(out / f"{program}.xml").getroot()
    channel = {e["TAG"]: e["INDX"] for e in _elements(ethernet, "RECEIVE")}
    assert inputs["POSCORR1"] == [int(channel[f"RKorr.{a}"]) for a in "XYZABC"]
    assert inputs["MAP2SEN_PINT1"] == [int(channel["DiO"])]
    assert params["MAP2SEN_PINT1"]["Index"] == str(rsi_files.STATUS_PINT)
    assert inputs["STOP1"] == [int(channel["Stop"])]
    # the robot's own limits sit outside the daemon's envelope (3 mm, 0.4°): ours act first
    assert (
        float(params["POSCORR1"]["UpperLimX"]) > 3 and float(params["POSCORR1"]["LowerLimX"]) < -3
    )
    assert float(params["POSCORR1"]["MaxRotAngle"]) > 0.4


def test_the_kr_c4_program_speaks_the_daemons_handshake(tmp_path):
    config, out = _export(tmp_path, job_input="Tech.C23")
    program = program_name(config.cell.name)
    raw = (out / f"{program}.src").read_bytes()
    assert b"\r\n" in raw and b"\n" not in raw.replace(b"\r\n", b"")  # the editor's line ends
    src = raw.decode()
    assert "{{" not in src and "}}" not in src
    assert re.search(rf"^DEF {program}\(JOB:IN\)", src, re.M)
    assert len(program) <= 24 and re.fullmatch(r"[a-z][a-z0-9_]*", program)
    assert f'RSI_CREATE("{program}.rsi"' in src
    assert "RSI_ON(#RELATIVE, #IPO_FAST)" in src and "RSI_MOVECORR()" in src
    assert "$TECHPAR_C[2,3] = JOB" in src and "$TECHPAR_C[2,3] = 0" in src
    bits = {int(b) for b in re.findall(r"\$SEN_PINT\[1\] B_AND (\d+)", src)}
    assert bits == {rsi_jobs.READY, rsi_jobs.DONE}
    assert f"VSD_WAIT_STATUS({rsi_jobs.DONE | rsi_jobs.FAILED}, 0," in src
    # a timeout ends the job: the correction job's limit is control.timeout + 5 s
    assert "$TIMER[7] = -17000" in src
    dat = (out / f"{program}.dat").read_text()
    assert f"DEFDAT {program} PUBLIC" in dat and "DECL GLOBAL INT VSD_RESULT" in dat
    # every block closes, every subprogram it calls exists
    assert krl_problems(src) == [] and krl_problems(dat) == []
    readme = (out / "README.txt").read_text()
    assert "SensorInterface" in readme and "KRC:\\R1\\Program" in readme


def test_the_kr_c2_files_are_tcp_with_the_late_package_limits(tmp_path):
    config, out = _export(tmp_path, transport="tcp", cycle=0.012)
    program = program_name(config.cell.name)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"{program}.xml", f"{program}.src", f"{program}.dat", "README.txt"]
    )
    root = ET.parse(out / f"{program}.xml").getroot()
    assert root.findtext("CONFIG/PROTOCOL") == "TCP"
    receive = {e["TAG"] for e in _elements(root, "RECEIVE")}
    assert "Stop" not in receive and "DiO" in receive  # no RSI_MOVECORR on a KR C2
    src = (out / f"{program}.src").read_text()
    assert krl_problems(src) == [] and krl_problems((out / f"{program}.dat").read_text()) == []
    assert f'ST_ETHERNET(HETH, 0, "{program}.xml")' in src
    assert "eERXmaxLatePackages, 100" in src and "ST_ON1(#BASE, 0)" in src
    assert "$TECHPAR_C[1,1] = JOB" in src
    assert "C:\\KRC\\ROBOTER\\INIT" in (out / "README.txt").read_text()


def test_the_3964r_files_carry_the_cells_port_settings(tmp_path):
    path = tmp_path / "serial.yaml"
    path.write_text(
        "cell: {name: s}\nrobot:\n  link: 3964r\n  serial: {port: /dev/ttyUSB4, baudrate: 19200,"
        " parity: O, stopbits: 2, priority: high}\nsensors: {}\nsignals: {}\n"
        "dofs: {train: [X]}\n"
    )
    out = tmp_path / "robot"
    assert main(["export-robot-config", str(path), "--out", str(out)]) == 0
    ini = (out / "serial.ini").read_text()
    assert "BAUD=19200" in ini and "STOP_BIT=2" in ini and "PARITY=1" in ini
    assert re.search(r"SOURCE_PRIORITY=0\b", ini)  # vsd is high here, so the robot is low
    shipped = Path(__file__).resolve().parents[1] / "etc" / "krl" / "vsd_3964r.src"
    assert (out / "vsd_3964r.src").read_bytes() == shipped.read_bytes()
    assert "/dev/ttyUSB4" in (out / "README.txt").read_text()


def test_export_refuses_what_it_cannot_write(tmp_path, capsys):
    path = _cell(tmp_path)
    path.write_text(path.read_text().replace("host: 127.0.0.1", "host: 0.0.0.0"))
    assert main(["export-robot-config", str(path), "--out", str(tmp_path / "o")]) == 1
    assert "pc_address" in capsys.readouterr().err
    out = tmp_path / "o2"
    args = ["export-robot-config", str(path), "--out", str(out)]
    assert main([*args, "--pc-address", "10.1.2"]) == 2
    assert main([*args, "--pc-address", "10.1.2.3"]) == 0
    root = ET.parse(next(out.glob("*[!i].xml"))).getroot()
    assert root.findtext("CONFIG/IP_NUMBER") == "10.1.2.3"
    no_stop = _cell(tmp_path, name="nostop")
    no_stop.write_text(
        no_stop.read_text().replace("job_input:", "exit_movecorr: false\n    job_input:")
    )
    assert main(["export-robot-config", str(no_stop), "--out", str(tmp_path / "o4")]) == 1
    assert "exit_movecorr" in capsys.readouterr().err
    bad = _cell(tmp_path, name="bad", job_input="DiL")
    assert main(["export-robot-config", str(bad), "--out", str(tmp_path / "o3")]) == 1
    assert "job_input" in capsys.readouterr().err


@pytest.mark.parametrize(("mode", "holdon"), [("relative", False), ("absolute", True)])
def test_a_controller_set_up_from_the_exported_file_speaks_to_the_daemon(tmp_path, mode, holdon):
    """The simulated controller reads our Ethernet XML like a real one; what it then sends
    is what the daemon's link reads (the job request where job_input says)."""
    config, out = _export(tmp_path, mode=mode, job_input="Tech.C14")
    xml = out / f"{program_name(config.cell.name)}.xml"
    robot_config = RobotLinkConfig.from_ethernet_config(xml, 0.004, mode, job_attribute="C14")
    assert (robot_config.host, robot_config.port, robot_config.transport) == (
        "127.0.0.1",
        49152,
        "udp",
    )
    assert robot_config.holdon == holdon  # relative: a late reply must not repeat a step
    assert robot_config.send == ("RIst", "RSol", "AIPos", "Delay", "Tech.C1")
    robot = SimulatedRsiRobot(robot_config, SimulatedRobot(RobotConfig(cycle=0.004)))
    robot.job = 2.0
    telegram = parse_robot_telegram(robot._telegram())
    assert telegram.tech["Tech.C14"] == 2.0 and telegram.delay == 0
    assert telegram.pose("RIst") == pytest.approx(tuple(robot.robot.reported_pose()), abs=1e-4)


def test_replies_carry_stop_only_once_a_job_has_ended():
    endpoint = RsiEndpoint(EndpointConfig(stop_bits=rsi_jobs.DONE | rsi_jobs.FAILED))
    telegram = b'<Rob Type="KUKA"><IPOC>1</IPOC></Rob>'
    for bits, stop in [
        (rsi_jobs.READY | rsi_jobs.BUSY, False),
        (rsi_jobs.READY | rsi_jobs.DONE, True),
        (rsi_jobs.FAILED, True),
        (rsi_jobs.READY, False),
    ]:
        endpoint.set_status(bits, None)
        assert (b"<Stop>1</Stop>" in endpoint.on_telegram(telegram, 0.0).data) == stop


# -- the link test ----------------------------------------------------------------------------


def _opened(port: str) -> int:
    """How often this process (where link-test runs) has the serial port open."""
    count = 0
    for fd in Path("/proc/self/fd").iterdir():
        with contextlib.suppress(OSError):  # an fd closed while we look
            count += os.readlink(fd) == port
    return count


def _once_bound(path: Path, then, ended: threading.Event) -> None:
    """``then()`` once the link listens — the cell's RSI port is taken, or its serial port
    open — unless the test ``ended`` first."""
    robot = yaml.safe_load(path.read_text())["robot"]
    if robot.get("link") == "3964r":
        while not ended.wait(0.02):
            # the stand-in holds its pty's port end open itself: the link is the second
            if _opened(robot["serial"]["port"]) > 1:
                then()
                return
        return
    rsi = robot["rsi"]
    kind = socket.SOCK_STREAM if rsi.get("transport") == "tcp" else socket.SOCK_DGRAM
    while not ended.wait(0.02):
        with socket.socket(socket.AF_INET, kind) as probe:
            try:
                probe.bind((rsi.get("host", "0.0.0.0"), rsi["port"]))
            except OSError:  # in use: the link has bound it
                then()
                return


def _link_test(path: Path, duration: float, robot_start=None, capsys=None, robot_stop=None):
    """vsd link-test in this process; ``robot_start`` runs once the link listens, and
    ``robot_stop`` just before the test ends (while the link still answers)."""
    timers, ended = [], threading.Event()
    if robot_start:  # a condition, not a delay: a busy machine starts the link slowly
        timers.append(threading.Timer(0, _once_bound, (path, robot_start, ended)))
    if robot_stop:
        timers.append(threading.Timer(duration - 0.3, robot_stop))
    for timer in timers:
        timer.start()
    try:
        code = main(["link-test", str(path), "--duration", str(duration), "--json"])
    finally:
        ended.set()
        for timer in timers:
            timer.cancel()
            if timer.is_alive():
                timer.join()
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.realtime
@pytest.mark.parametrize(("transport", "cycle"), [("udp", 0.004), ("tcp", 0.012)])
def test_link_test_passes_a_healthy_robot_and_never_moves_it(tmp_path, capsys, transport, cycle):
    kind = socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM
    # the link as a healthy cell PC runs it: at real-time priority where permitted
    port = _free_port(kind)
    path = _cell(tmp_path, transport=transport, port=port, cycle=cycle, realtime_priority=50)
    config = load_config(path)
    physics = SimulatedRobot(RobotConfig(cycle=cycle))
    start_pose = physics.reported_pose().copy()
    robot = SimulatedRsiRobot(
        RobotLinkConfig(port=config.robot.rsi.port, transport=transport, cycle=cycle),
        physics,
    )
    # late replies: a busy machine may make some late (more so where real-time priority is
    # not permitted); no more than a minimal echo at the same priority has meanwhile
    started = time.monotonic()
    try:
        with FloorBeside(transport, cycle) as meter:
            code, result = _link_test(path, 4.0, robot.start, capsys)
    finally:
        robot.stop()
    floor = meter.floor
    # (link-test's count is the robot's; the robot starts once the link has bound its port,
    # and those before the link served its first reply are the link's start)
    assert result["late_seen_by_robot"] <= robot.late_replies
    episodes = robot.late_episodes - (robot.unanswered_at_start > 0)
    assert episodes <= floor.late_episode_bar(result["telegrams"]), (result, floor)
    # the stand-in shares this busy process: its own stalls show as IPOC gaps and link
    # breaks, no more of them than it had; nothing else may keep the verdict from "ready"
    assert result["missed_cycles"] <= robot.skipped_cycles, result
    assert result["links_lost"] <= robot.stalls, result
    own = (" replies late ", "never arrived (IPOC gaps)", "the link broke")
    assert [p for p in result["problems"] if not any(o in p for o in own)] == [], result
    assert result["ready"] == (code == 0) == result["summary"].endswith("link ready")
    # what the stand-in sent (it may have sent a few more after the test's last look)
    assert 0 < result["telegrams"] <= robot.telegrams_sent and result["bad_telegrams"] == 0
    # the cycle the telegrams arrived at is the one they were sent at
    sent_cycle = float(np.median(np.diff(robot.send_times)))
    assert result["cycle_s"] == pytest.approx(sent_cycle, rel=0.1)
    # the stand-in counts milliseconds; the cycles it skipped while stalled (a pause of this
    # process) widen the average step, by at most all of them over the telegrams counted
    step = round(cycle * 1000)
    widest = step * (result["telegrams"] + robot.skipped_cycles) / result["telegrams"]
    assert step <= result["ipoc_step"] <= round(widest + 0.5), robot.skipped_cycles
    assert result["reply_latency_s"]["p50"] < floor.latency_bar(0.5, cycle), floor
    assert result["pose"] == pytest.approx(list(start_pose), abs=1e-3)
    assert np.allclose(physics.reported_pose(), start_pose)
    # it may break off once the link has closed (4 s after link-test began), not before
    assert not robot.broke_off or robot.broke_off_at > started + 4.0


def test_link_test_names_a_cycle_that_does_not_match(tmp_path, capsys):
    path = _cell(tmp_path, port=_free_port(), cycle=0.004)
    port = load_config(path).robot.rsi.port
    robot = SimulatedRsiRobot(
        RobotLinkConfig(port=port, cycle=0.012), SimulatedRobot(RobotConfig(cycle=0.012))
    )
    try:
        code, result = _link_test(path, 3.0, robot.start, capsys)
    finally:
        robot.stop()
    assert code == 1 and not result["ready"]
    assert "every 12.0 ms but robot.rsi.cycle is 4 ms" in result["summary"]


def test_link_test_without_a_robot_says_what_to_check(tmp_path, capsys):
    path = _cell(tmp_path, port=_free_port())
    code = main(["link-test", str(path), "--duration", "1"])
    out = capsys.readouterr().out
    assert code == 1
    assert "no robot: no telegram from 127.0.0.1 on udp port" in out and "IP_NUMBER" in out


def test_link_test_on_a_port_the_daemon_holds_says_so(tmp_path, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        path = _cell(tmp_path, port=taken.getsockname()[1])
        assert main(["link-test", str(path), "--duration", "1"]) == 1
    assert "systemctl stop vsd" in capsys.readouterr().err


def test_the_figures_line_reads_the_whole_test():
    figures = {
        "reply_latency_s": {"p50": 0.0002, "p99": 0.0004, "p999": 0.0009, "max": 0.0021},
        "cycle_s": 0.012, "cycle_jitter_p99_s": 0.0003, "missed_cycles": 0, "bad_telegrams": 0,
        "ipoc_step": 12, "realtime": True,
    }  # fmt: skip
    assert figures_line(figures) == (
        "reply latency p50 0.200 ms, p99 0.400 ms, p99.9 0.900 ms, max 2.100 ms; cycle 12.00 "
        "ms, jitter p99 0.30 ms; 0 missed, 0 bad, IPOC +12; real-time priority"
    )


def test_the_verdict_counts_late_replies_against_a_budget():
    figures = {
        "telegrams": 20_000, "foreign_datagrams": 0, "refused_connections": 0,
        "configured_cycle_s": 0.004, "cycle_s": 0.004, "bad_telegrams": 0, "late": 2,
        "links_lost": 0, "missed_cycles": 0,
    }  # fmt: skip
    assert rsi_verdict(figures, "udp", "10.0.0.2", 49152)[:2] == (
        True,
        "robot connected, 4 ms cycle, 2 late in 20000: link ready",
    )
    ready, summary, _ = rsi_verdict({**figures, "late": 3}, "udp", "10.0.0.2", 1)
    assert not ready and "3 of 20000 replies late" in summary and "realtime_priority" in summary
    ready, summary, _ = rsi_verdict(
        {**figures, "telegrams": 0, "foreign_datagrams": 40}, "udp", "10.0.0.2", 1
    )
    assert not ready and "robot.rsi.robot_address" in summary


def test_link_test_over_3964r_answers_but_never_sends_a_move(tmp_path, capsys):
    robot = KrlRobotSimulator(
        settings=Settings(priority="high", zvz=0.05, qvz=0.3, block_wait=0.6, alternating=True)
    )
    path = tmp_path / "serial.yaml"
    path.write_text(
        f"cell: {{name: s}}\nrobot:\n  link: 3964r\n  serial: {{port: {robot.port}, zvz: 0.05, "
        "qvz: 0.3, block_wait: 0.6}\nsensors: {}\nsignals: {}\ndofs: {train: [X]}\n"
    )
    try:
        code, result = _link_test(path, 3.0, robot.start, capsys)
        robot.join(5)
    finally:
        robot.stop()
    assert code == 0, result
    assert result["verbs"] == ["HELLO", "TRAIN"] and result["bcc_errors"] == 0
    assert robot.program.moves == 0 and robot.program.outcome.startswith("failed: LINKTEST")


@needs_rsipi
def test_rsipi_configured_by_our_exported_file_passes_the_link_test(tmp_path, capsys):
    """An independent robot emulator reads the Ethernet configuration we export (IP_NUMBER,
    PORT, SENTYPE, the element lists) and talks to ``vsd link-test``."""
    config, out = _export(tmp_path, port=_free_port())
    ethernet = out / f"{program_name(config.cell.name)}.xml"
    capsys.readouterr()  # the export's own report
    emulator, outputs = [], []

    def start():
        emulator.append(start_emulator(ethernet, tmp_path))

    def stop():
        while emulator:
            outputs.append(stop_emulator(emulator.pop()))

    try:
        _, result = _link_test(tmp_path / "door-left-3.yaml", 6.0, start, capsys, stop)
    finally:
        stop()  # (nothing left to stop when it ran)
    output = "\n".join(outputs)
    assert result["telegrams"] > 200 and result["bad_telegrams"] == 0, output
    assert "BROKE OFF" not in output, output
    assert result["foreign_datagrams"] == 0 and result["ipoc_step"] is not None
    # the emulator is stopped just before the test ends, while our link still answers (its
    # statistics then show no break-off), so the link sees it go: one loss, at the end. It
    # is not real-time either: on a loaded machine a few replies come late, and it waits
    # for each reply before its --delay, so its period is longer than 4 ms; a stall of it
    # longer than the link's watchdog is a loss, with the silence to show for it.
    assert result["links_lost"] <= result["silences"] + 1, result
    expected = ("broke", "late", "the robot sends every")
    others = [p for p in result["problems"] if not any(e in p for e in expected)]
    assert not others, result["problems"]


def _link_test_once_the_robot_sends(cell: Path, capsys, deadline: float) -> tuple[int, dict]:
    """vsd link-test, again while no telegram came: a broken-off stand-in is restarted by
    the bench (a process of its own, which takes its time on a busy machine)."""
    while True:
        code = main(["link-test", str(cell), "--duration", "3", "--json"])
        result = json.loads(capsys.readouterr().out)
        if result["telegrams"] or time.monotonic() > deadline:
            return code, result


def test_the_simulated_hardware_is_a_bench_for_the_commissioning_commands(tmp_path, capsys):
    """`vsd simulate --hardware-only`: the commands run against it as against a cell, and
    the robot program comes back after each link test ends (RSI broke off: restarted)."""
    import queue
    import subprocess
    import sys

    port = _free_port()
    command = [sys.executable, "-m", "vsd.cli.main", "simulate", "--hardware-only"]
    bench = subprocess.Popen(
        [*command, "--storage", str(tmp_path), "--rsi-port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in bench.stdout])
    reader.start()
    try:
        seen, deadline = [], time.monotonic() + 60
        while not any(line.startswith("cell file:") for line in seen):
            assert time.monotonic() < deadline and bench.poll() is None, seen
            with contextlib.suppress(queue.Empty):
                seen.append(lines.get(timeout=1.0))
        cell = tmp_path / "cell.yaml"
        for _ in range(2):  # the second time the stand-in has broken off and come back
            with FloorBeside("udp", 0.004) as meter:
                code, result = _link_test_once_the_robot_sends(cell, capsys, deadline + 60)
            assert result["ready"] == (code == 0) and result["telegrams"] > 0, result
            assert result["bad_telegrams"] == 0 and result["ipoc_step"] == 4, result
            assert result["cycle_s"] == pytest.approx(0.004, rel=0.1), result
            # the stand-in shares the busy machine with the bench: late replies and breaks
            # only where a minimal echo beside it (its own stand-in) also had its cycles
            # disturbed meanwhile; on a quiet moment the bench's link is ready
            floor = meter.floor
            own = (" replies late ", "never arrived (IPOC gaps)", "the link broke")
            assert [p for p in result["problems"] if not any(o in p for o in own)] == [], result
            assert result["ready"] or floor.late_replies + floor.own_missed_cycles > 0, (
                result,
                floor,
            )
        code = main(["sensor-test", str(cell), "dz1", "--duration", "1.5", "--json"])
        assert code == 0, capsys.readouterr().out
        assert (tmp_path / "robot-files" / "vsd_simulated.xml").exists()
    finally:
        bench.terminate()
        bench.wait(timeout=30)
        reader.join(10)
    assert bench.returncode == 0, "".join(seen) + "".join(lines.queue)


def _watched(snapshots) -> RobotWatch:
    """A RobotWatch fed recorded link snapshots: (IPOC, telegrams, replies, Delay, lost)."""
    watch = RobotWatch()
    for ipoc, telegrams, replies, delay, lost in snapshots:
        watch.see(ipoc, telegrams, replies, delay, lost)
    return watch


def test_the_robots_delay_counts_from_the_first_telegram_after_the_first_reply():
    # the robot sent into the void before the link listened (Delay 40), and its first
    # telegram's reply is the link's start: from telegram 2 on each Delay step is late
    watch = _watched([(0, 0, 0, 0, 0), (1000, 1, 1, 40, 0), (1004, 2, 2, 41, 0)])
    assert watch.late == 0
    watch.see(1404, 102, 102, 41, 0)
    assert watch.late == 0
    watch.see(1804, 202, 202, 44, 0)  # three late replies while the link served
    assert watch.late == 3
    # a new RSI session (Delay from zero again) counts what it counted with the link serving
    watch.see(9000, 260, 260, 2, 1)
    assert watch.late == 5


def test_a_session_begun_before_the_link_listened_may_break_off_on_its_own_count():
    # the robot had sent into the void (Delay 90 of its Timeout 100): it broke off 12
    # telegrams in, before our replies could reset its count; a new session came
    watch = _watched([(1000, 1, 1, 90, 0), (1008, 3, 3, 92, 0), (1044, 12, 12, 99, 1)])
    watch.see(7000, 40, 40, 0, 1)
    assert watch.inherited_losses == 1 and watch.late == 7
    watch.see(7400, 140, 140, 0, 2)  # the next loss is the link's own
    assert watch.inherited_losses == 1
    # a robot that started with the link listening has nothing to inherit
    assert (
        _watched([(1000, 1, 1, 0, 0), (1008, 3, 3, 0, 0), (1044, 12, 12, 0, 1)]).inherited_losses
        == 0
    )
    # nor one whose loss came after its Timeout's worth of our replies
    late_loss = _watched([(1000, 1, 1, 90, 0), (1400, 101, 101, 90, 0), (1440, 111, 111, 90, 1)])
    assert late_loss.inherited_losses == 0


def test_the_ipoc_step_is_the_median_step_not_the_mean_across_a_robot_stall():
    # 4 ms steps, with one stall of the robot that skipped 250 cycles (IPOC +1000 ms)
    snapshots = [(0, 0, 0, 0, 0), (1000, 1, 1, 0, 0)]
    ipoc, telegrams = 1000, 1
    for stall in (0, 0, 1000, 0, 0):
        ipoc, telegrams = ipoc + 25 * 4 + stall, telegrams + 25
        snapshots.append((ipoc, telegrams, telegrams, 0, 0))
    assert _watched(snapshots).ipoc_step == 4
    assert _watched(snapshots[:2]).ipoc_step is None  # one telegram: no step yet


def test_the_figures_count_the_robots_silences_a_lost_link_needs():
    from types import SimpleNamespace

    from vsd.commissioning.link_test import rsi_figures

    names = ("telegrams", "replies", "bad_telegrams", "missed_cycles", "ipoc_jumps")
    counters = dict.fromkeys((*names, "links_lost", "robot_delay"), 0)
    counters.update(telegrams=6, replies=6, links_lost=1, refused_connections=0)
    counters["foreign_datagrams"] = 0
    state = SimpleNamespace(
        counters=counters, link="linked", rist=(0.0,) * 6, realtime=False, ipoc=1
    )
    arrivals = np.array([0.0, 0.004, 0.008, 0.060, 0.064, 0.068])  # one 52 ms silence
    start = {**dict.fromkeys(counters, 0), "watch": RobotWatch()}
    figures = rsi_figures(state, np.zeros(6), arrivals, 0.004, start, 1.0, watchdog=0.02)
    assert figures["silences"] == 1 and figures["links_lost"] == 1
    _, summary, _ = rsi_verdict({**figures, "telegrams": 6}, "udp", "10.0.0.2", 1)
    assert "the link broke 1 times during the test (the robot fell silent 1 times" in summary
