"""``vsd export-robot-config``: everything that goes onto the robot controller, written
from the cell YAML so that it matches the daemon (address, port, SENTYPE, elements,
correction mode, job handshake, timeouts, limits), with a README saying where each file
goes. One robot generation per cell: RSI over UDP → KR C4/C5, RSI over TCP → KR C2,
3964R → the serial KRL program and its port settings.
"""

from __future__ import annotations

import re
import shutil
from importlib import resources
from pathlib import Path

from vsd.commissioning import rsi_files
from vsd.commissioning.rsi_files import ExportError
from vsd.config import CellConfig
from vsd.daemon import rsi_jobs
from vsd.daemon.modelling import config_hash
from vsd.daemon.training import TrainingPlan

KRL_DIR = Path(__file__).resolve().parents[1] / "data" / "krl"  # etc/krl links here
TIMER = 7  # $TIMER the generated programs use (change if the cell's programs use it)
INTERRUPT = 21  # interrupt number of the job timeout


def program_name(cell: str) -> str:
    """A KRL module name (letters, digits, _; 24 characters at most) for the cell."""
    name = "vsd_" + re.sub(r"[^A-Za-z0-9]+", "_", cell).strip("_").lower()
    return name[:24].rstrip("_")


def render(template: str, values: dict) -> str:
    text = resources.files("vsd.commissioning").joinpath("templates", template).read_text()
    for key, value in values.items():
        text = text.replace("{{" + key + "}}", str(value))
    left = re.findall(r"\{\{(\w+)\}\}", text)
    if left:
        raise RuntimeError(f"template {template}: no value for {', '.join(sorted(set(left)))}")
    return text.replace("\n", "\r\n")  # the controller's editor expects DOS line ends


def _krl_values(config: CellConfig, source: str, address: str) -> dict:
    rsi = config.robot.rsi
    generator, parameter = rsi_files.job_parameter(rsi.job_input)
    _, receive = rsi_files.channels(rsi)
    status_channel = next(c.index for c in receive if c.tag == "DiO")
    train_s = TrainingPlan.from_config(config).duration() + 30.0
    correct_s = config.control.timeout + 5.0
    program = program_name(config.cell.name)
    return {
        "program": program,
        "cell": config.cell.name,
        "source": Path(source).name,
        "transport": rsi.transport.upper(),
        "pc_address": address,
        "port": rsi.port,
        "sentype": rsi.sentype,
        "mode_text": rsi.mode,
        "mode_keyword": rsi.mode.upper(),
        "absolute_flag": 1 if rsi.mode == "absolute" else 0,
        "element": rsi.element,
        "cycle_ms": round(rsi.cycle * 1000),
        "ipo_mode": "IPO_FAST" if rsi.cycle < 0.01 else "IPO",
        "context": f"{program}.rsi",
        "config_file": f"{program}.xml",
        "job_input": rsi.job_input,
        "generator": generator,
        "parameter": parameter,
        "status_pint": rsi_files.STATUS_PINT,
        "status_channel": status_channel,
        "status_ready": rsi_jobs.READY,
        "status_done": rsi_jobs.DONE,
        "status_failed": rsi_jobs.FAILED,
        "status_end": rsi_jobs.DONE | rsi_jobs.FAILED,
        "status_end_any": -1,
        "timer": TIMER,
        "interrupt": INTERRUPT,
        "train_timeout_ms": round(train_s * 1000),
        "correct_timeout_ms": round(correct_s * 1000),
        "ready_wait_ms": 2000,
        "clear_wait_ms": 2000,
        "timeout_cycles": rsi.timeout_cycles,
        "late_percent": 50,
        "late_window": 1000,
    }


def export(config: CellConfig, source: str, out: Path, pc_address: str | None = None) -> list[Path]:
    """Write the robot files for this cell into ``out``; return the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    link = config.robot.link
    if link == "3964r":
        written = _export_3964r(config, out)
    else:
        rsi = config.robot.rsi
        if rsi.transport == "udp" and not rsi.exit_movecorr:
            raise ExportError(
                "robot.rsi.exit_movecorr is false: the KR C4 program's RSI_MOVECORR ends on "
                "vsd's Stop, without it every job would end by its timeout"
            )
        address = rsi_files.pc_address(rsi, pc_address)
        values = _krl_values(config, source, address)
        program = values["program"]
        files = {f"{program}.xml": rsi_files.ethernet_config(rsi, address)}
        if rsi.transport == "udp":
            envelope = config.control.limits("envelope")
            files[f"{program}.rsi.xml"] = rsi_files.context(rsi, envelope, f"{program}.xml")
            files[f"{program}.src"] = render("kr_c4.src", values)
            files[f"{program}.dat"] = render("kr_c4.dat", values)
        else:
            files[f"{program}.src"] = render("kr_c2.src", values)
            files[f"{program}.dat"] = render("kr_c2.dat", values)
        if config.positions:
            src, dat = f"{program}.src", f"{program}.dat"
            files[src], files[dat] = with_positions(config, values, files[src], files[dat])
        written = []
        for name, text in files.items():
            path = out / name
            path.write_text(text, newline="")
            written.append(path)
    readme = out / "README.txt"
    readme.write_text(_readme(config, source, [p.name for p in written]))
    return [*written, readme]


E6POS_ZERO = (
    "{X 0.0,Y 0.0,Z 0.0,A 0.0,B 0.0,C 0.0,S 0,T 0,E1 0.0,E2 0.0,E3 0.0,E4 0.0,E5 0.0,E6 0.0}"
)


def with_positions(config: CellConfig, values: dict, src: str, dat: str) -> tuple[str, str]:
    """The RSI program of a cell with positions: one program taking the job and the
    position's number; it goes to that position's taught point (VSD_P<number>) and sends
    the number as the position input with the job. An unknown number stops it there."""
    rsi, program = config.robot.rsi, values["program"]
    generator, parameter = rsi_files.job_parameter(rsi.position_input)
    positions = config.positions or {}
    cases = "".join(
        f"CASE {p.number}\r\n  PTP VSD_P{p.number}                   ; position {name}\r\n"
        for name, p in positions.items()
    )
    approach = (
        "SWITCH POSITION                 ; the position's taught point; vsd trained there\r\n"
        f"{cases}DEFAULT\r\n  VSD_RESULT = 8\r\n"
        "  HALT                          ; not a position of this cell\r\n"
        "  RETURN\r\nENDSWITCH\r\n"
    )
    job = f"$TECHPAR_C[{values['generator']},{values['parameter']}] = JOB"
    listed = ", ".join(f"{p.number} {name}" for name, p in positions.items())
    replace = [
        (
            f"DEF {program}(JOB:IN)\r\n",
            f"DEF {program}(JOB:IN, POSITION:IN)\r\n"
            f"; positions (POSITION, taught as VSD_P<number>): {listed}; VSD_RESULT 8: not one\r\n",
        ),
        ("DECL INT JOB, ", "DECL INT JOB, POSITION, "),
        (
            f"  {job}\r\n",
            f"  $TECHPAR_C[{generator},{parameter}] = POSITION   ; "
            f"{rsi.position_input}\r\n  {job}\r\n",
        ),
    ]
    for old, new in replace:
        if old not in src:
            raise ExportError(f"the KRL template has no {old.strip()!r} to extend for positions")
        src = src.replace(old, new, 1)
    src = re.sub(r"PTP VSD_NOMINAL[^\r]*\r\n", lambda _m: approach, src, count=1)
    points = "".join(
        f"DECL E6POS VSD_P{p.number}={E6POS_ZERO}   ; position {name}: teach it\r\n"
        for name, p in positions.items()
    )
    src = src.replace("VSD_NOMINAL", "VSD_P<POSITION>")  # what the comments say
    taught = "; VSD_P<number>: teach each position's point here (the pose vsd trains there)\r\n"
    dat = re.sub(
        r"; VSD_NOMINAL:.*?DECL E6POS VSD_NOMINAL=[^\r]*\r\n",
        lambda _m: taught + points,
        dat,
        count=1,
        flags=re.S,
    )
    return src, dat


def serial_with_positions(src: str) -> str:
    """The 3964R program of a cell with positions: ``vsd_3964r(POSITION)``, started with
    the robot at that position's taught point; NOMINAL, TRAIN and CORR name the position."""
    replace = [
        ("DEF vsd_3964r( )", "DEF vsd_3964r(POSITION:IN)"),
        ("DECL INT HANDLE,", "DECL INT POSITION, HANDLE,"),
        (
            '%f %f %f %f %f %f", X, Y, Z, A, B, C)',
            '%f %f %f %f %f %f %d", X, Y, Z, A, B, C, POSITION)',
        ),
        (
            "NOMINAL = $POS_ACT          ; the working point",
            "NOMINAL = $POS_ACT          ; the position's taught point",
        ),
    ]
    for old, new in replace:
        if old not in src:
            raise ExportError(f"vsd_3964r.src has no {old!r} to extend for positions")
        src = src.replace(old, new, -1 if "%f" in old else 1)  # NOMINAL, TRAIN and CORR: all
    return src


def _export_3964r(config: CellConfig, out: Path) -> list[Path]:
    """The shipped 3964R program (its telegrams do not depend on the cell) and the port
    settings of this cell's ``robot.serial``, with the robot's priority opposite vsd's."""
    serial = config.robot.serial
    written = []
    for name in ("vsd_3964r.src", "vsd_3964r.dat"):
        shutil.copyfile(KRL_DIR / name, out / name)
        written.append(out / name)
    if config.positions:
        path = out / "vsd_3964r.src"
        path.write_bytes(serial_with_positions(path.read_bytes().decode("ascii")).encode("ascii"))
    parity = {"N": 0, "O": 1, "E": 2}[serial.parity]
    robot_high = serial.priority == "low"
    ini = (
        "; Serial settings for vsd's 3964R link (generated by vsd export-robot-config for cell "
        f"{config.cell.name}).\n"
        "; Key names differ between KSS versions: compare with your CREAD/CWRITE manual and "
        "keep the values.\n"
        "[COM3]\n"
        f"BAUD={serial.baudrate}\n"
        "CHAR_LEN=8\n"
        f"STOP_BIT={serial.stopbits}\n"
        f"PARITY={parity}              ; 0 none, 1 odd, 2 even\n"
        "[3964R]\n"
        f"CHAR_TIMEOUT={round(serial.zvz * 1000)}      ; ZVZ, ms\n"
        f"QUITE_TIMEOUT={round(serial.qvz * 1000)}    ; QVZ, ms\n"
        "TRANS_TIMEOUT=6       ; transmission attempts\n"
        "MAX_TX_BUFFER=2\n"
        "MAX_RX_BUFFER=10\n"
        "SIZE_RX_BUFFER=200    ; a telegram is at most 200 characters\n"
        f"SOURCE_PRIORITY={1 if robot_high else 0}     ; vsd's priority is "
        f"{serial.priority}: the two must differ\n"
    )
    (out / "serial.ini").write_text(ini)
    written.append(out / "serial.ini")
    return written


def _readme(config: CellConfig, source: str, names: list[str]) -> str:
    link = config.robot.link
    head = [
        f"Robot-side files for cell {config.cell.name}",
        f"generated by `vsd export-robot-config {Path(source).name}` "
        f"(configuration {config_hash(config)[:12]}); regenerate them whenever the cell YAML "
        "changes, and install all of them together.",
        "",
    ]
    if link == "3964r":
        serial = config.robot.serial
        body = [
            "3964R (serial, CREAD/CWRITE):",
            "  vsd_3964r.src, vsd_3964r.dat  ->  KRC:\\R1\\Program\\ (expert mode)",
            "  serial.ini                    ->  the values of the robot's serial port:",
            "      KR C2: C:\\KRC\\ROBOTER\\INIT\\SERIAL.INI; KR C4: WorkVisual",
            f"  vsd side: {serial.port}, {serial.baudrate} baud, 8{serial.parity}"
            f"{serial.stopbits}, priority {serial.priority}.",
            "  Connect a null-modem cable, start vsd, then run vsd_3964r with the robot at",
            "  the working point.",
        ]
        return "\n".join(head + body) + "\n"
    rsi = config.robot.rsi
    program = program_name(config.cell.name)
    mode_note = (
        "HOLDON=0 on the correction elements: a late reply adds nothing (relative mode)."
        if rsi.mode == "relative"
        else "HOLDON=1 on the correction elements: a late reply keeps the total (absolute)."
    )
    if rsi.transport == "udp":
        body = [
            "KR C4/C5, RSI 3 and later (UDP):",
            f"  {program}.xml      ->  C:\\KRC\\ROBOTER\\Config\\User\\Common\\SensorInterface\\",
            "                         (the ETHERNET object's configuration: IP_NUMBER, PORT,",
            "                         SENTYPE, the SEND and RECEIVE elements)",
            f"  {program}.rsi.xml  ->  the RSI context (signal flow): ETHERNET1 -> POSCORR1",
            "                         (or AXISCORR1), DiO -> MAP2SEN_PINT1 ($SEN_PINT[1]),",
            "                         Stop -> STOP1 (ends RSI_MOVECORR). RSI 3.x: open it in",
            "                         RSIVisual and deploy it to the SensorInterface folder",
            f"                         as {program}.rsi; RSI 4.x (.rsix): build the same",
            "                         objects in WorkVisual's RSI editor from this file.",
            f"  {program}.src/.dat ->  KRC:\\R1\\Program\\ (expert mode). Teach VSD_NOMINAL,",
            f"                         then call {program}(1) to train and {program}(2) in",
            "                         every production cycle; VSD_RESULT says how it ended.",
            "",
            f"vsd side: {rsi.transport} port {rsi.port} on {rsi.host}, only "
            f"{rsi.robot_address} is answered, {round(rsi.cycle * 1000)} ms cycle, "
            f"{rsi.mode} {rsi.element}, job request {rsi.job_input}.",
        ]
    else:
        body = [
            "KR C2, Ethernet RSI XML (RSI 2.x, TCP):",
            f"  {program}.xml      ->  C:\\KRC\\ROBOTER\\INIT\\ (the ST_ETHERNET configuration)",
            f"  {program}.src/.dat ->  KRC:\\R1\\Program\\ (expert mode); teach VSD_NOMINAL,",
            f"                         call {program}(1) to train, {program}(2) to correct.",
            "                         Late-package limits: maxLatePackages "
            f"{rsi.timeout_cycles}, 50 % of 1000.",
            "",
            f"vsd side: tcp port {rsi.port} on {rsi.host}, one connection, only from "
            f"{rsi.robot_address}.",
        ]
    body += [
        mode_note,
        "Corrections are in BASE: the daemon pairs them with RIst, which is in BASE too.",
        "Prove the link before training: `vsd link-test CELL.yaml` answers zero corrections.",
    ]
    return "\n".join(head + body) + "\n"


__all__ = ["ExportError", "export", "program_name"]
