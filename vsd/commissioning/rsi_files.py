"""The robot controller's RSI files, generated from the cell YAML so that they match the
daemon exactly: the Ethernet configuration (KR C4/C5 RSI 3+: UDP; KR C2 "Ethernet RSI
XML": TCP) and, for KR C4/C5, the RSI context's object list.

What the daemon reads and writes is one table, ``channels(rsi)``: the exporter writes it
into the XML, and the tests check the XML against the telegram parser and the reply
builder, so the two cannot drift apart.

Safety in the element list: the correction elements carry HOLDON=0 in relative mode
(a late reply then adds nothing; HOLDON=1 would repeat the last increment and keep the
robot moving) and HOLDON=1 in absolute mode (a late reply keeps the robot where it is).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

from drivers.kuka_rsi.telegram import CORRECTION_ELEMENTS
from vsd.config import JOB_INPUT, RsiLinkConfig
from vsd.daemon.rsi_jobs import movecorr_stop

STATUS_PINT = 1  # the daemon's DiO status arrives in the robot program as $SEN_PINT[1]
MOVECORR_STOP_MODE = 4  # STOP object mode: end RSI_MOVECORR (not an RSI error stop)


class ExportError(ValueError):
    """The configuration cannot be turned into robot files (names the key and the fix)."""


@dataclass(frozen=True)
class Channel:
    tag: str  # as written in the Ethernet configuration
    type: str  # BOOL, LONG, DOUBLE, STRING
    index: str  # "INTERNAL" or the RSI object channel number
    holdon: int | None = None  # RECEIVE only: keep the last value on a late reply
    why: str = ""


def job_parameter(job_input: str) -> tuple[int, int]:
    """'Tech.C11' → (generator 1, parameter 1): the robot writes $TECHPAR_C[1,1]."""
    found = JOB_INPUT.fullmatch(job_input)
    if not found:
        raise ExportError(f"robot.rsi.job_input {job_input!r} is not Tech.C<1-6><1-10>")
    return int(found.group(1)), int(found.group(2))


def channels(rsi: RsiLinkConfig) -> tuple[list[Channel], list[Channel]]:
    """(SEND, RECEIVE): what the robot sends the daemon and what it takes from its replies."""
    generator, _ = job_parameter(rsi.job_input)
    send = [
        Channel("DEF_RIst", "DOUBLE", "INTERNAL", why="actual pose: training trace, control"),
        Channel("DEF_RSol", "DOUBLE", "INTERNAL", why="setpoint pose: diagnostics"),
        # every element: the training fits the joint play model's joint map from RIst and
        # AIPos; axis corrections are compared by them
        Channel("DEF_AIPos", "DOUBLE", "INTERNAL", why="axis angles: joint map, joint play"),
        Channel("DEF_Delay", "LONG", "INTERNAL", why="late replies seen by the robot"),
        Channel(f"DEF_Tech.C{generator}", "DOUBLE", "INTERNAL", why="job request"),
    ]
    correction_holdon = 0 if rsi.mode == "relative" else 1
    receive = [Channel("DEF_EStr", "STRING", "INTERNAL", why="the daemon's state as text")]
    axes = CORRECTION_ELEMENTS[rsi.element]
    for number, axis in enumerate(axes, start=1):
        receive.append(
            Channel(
                f"{rsi.element}.{axis}",
                "DOUBLE",
                str(number),
                correction_holdon,
                "correction (relative: increment per cycle, absolute: total)",
            )
        )
    receive.append(
        Channel("DiO", "LONG", str(len(axes) + 1), 1, f"status bits → $SEN_PINT[{STATUS_PINT}]")
    )
    if movecorr_stop(rsi):
        receive.append(Channel("Stop", "BOOL", str(len(axes) + 2), 0, "ends RSI_MOVECORR"))
    return send, receive


def pc_address(rsi: RsiLinkConfig, override: str | None = None) -> str:
    address = override or rsi.pc_address or rsi.host
    if address in ("0.0.0.0", ""):
        raise ExportError(
            "robot.rsi.host is 0.0.0.0 (all interfaces), so the robot's IP_NUMBER is unknown: "
            "set robot.rsi.pc_address to the cell PC's address on the robot network "
            "(or give --pc-address)"
        )
    return address


def ethernet_config(rsi: RsiLinkConfig, address: str) -> str:
    """The Ethernet configuration XML the robot's ETHERNET object (KR C4) or ST_ETHERNET
    object (KR C2) reads."""
    root = ET.Element("ROOT")
    config = ET.SubElement(root, "CONFIG")
    ET.SubElement(config, "IP_NUMBER").text = address
    ET.SubElement(config, "PORT").text = str(rsi.port)
    if rsi.transport == "tcp":
        ET.SubElement(config, "PROTOCOL").text = "TCP"
    ET.SubElement(config, "SENTYPE").text = rsi.sentype
    ET.SubElement(config, "ONLYSEND").text = "FALSE"
    send, receive = channels(rsi)
    for section, chosen in (("SEND", send), ("RECEIVE", receive)):
        elements = ET.SubElement(ET.SubElement(root, section), "ELEMENTS")
        for channel in chosen:
            attributes = {"TAG": channel.tag, "TYPE": channel.type, "INDX": channel.index}
            if channel.holdon is not None:
                attributes["HOLDON"] = str(channel.holdon)
            ET.SubElement(elements, "ELEMENT", attributes)
    ET.indent(root)
    notes = [
        "generated by vsd export-robot-config: regenerate it when the cell YAML changes",
        f"vsd listens on {rsi.transport.upper()} port {rsi.port} and answers only "
        f"{rsi.robot_address}; SENTYPE must equal robot.rsi.sentype",
    ]
    header = "".join(f"<!-- {note} -->\n" for note in notes)
    return header + ET.tostring(root, encoding="unicode") + "\n"


def _object(parent, kind: str, type_id: int, name: str, params: list, inputs=()) -> None:
    obj = ET.SubElement(parent, "RSIObject", ObjType=kind, ObjTypeID=str(type_id), ObjID=name)
    if inputs:
        into = ET.SubElement(obj, "Inputs")
        for number, (source, output) in enumerate(inputs, start=1):
            ET.SubElement(into, "Input", InIdx=str(number), OutObjID=source, OutIdx=str(output))
    values = ET.SubElement(obj, "Parameters")
    for number, (key, value) in enumerate(params, start=1):
        ET.SubElement(values, "Parameter", Name=key, ParamID=str(number), ParamValue=str(value))


def robot_limits(envelope: tuple) -> tuple:
    """The robot's own correction limits: wider than the daemon's envelope (which acts
    first), so that they only catch what the daemon could never send."""
    return tuple(round(max(2.0 * value, value + 1.0), 3) for value in envelope)


def context(rsi: RsiLinkConfig, envelope: tuple, config_file: str) -> str:
    """The RSI context (signal flow) as an RSIVisual object list (.rsi.xml): ETHERNET in,
    POSCORR or AXISCORR (corrections in BASE), MAP2SEN_PINT (status), STOP (job end)."""
    root = ET.Element(
        "RSIObjects",
        {
            "xmlns:xsi": "http://www.w3.org/2001/XMLSchema-instance",
            "xsi:noNamespaceSchemaLocation": "/Roboter/Config/System/Common/Schemes/RSIContext.xsd",
        },
    )
    _, receive = channels(rsi)
    outputs = {c.tag: int(c.index) for c in receive if c.index != "INTERNAL"}
    element = rsi.element
    axes = CORRECTION_ELEMENTS[element]
    limits = robot_limits(envelope)
    _object(
        root,
        "ETHERNET",
        64,
        "ETHERNET1",
        [("ConfigFile", config_file), ("Timeout", rsi.timeout_cycles)],
    )
    correction_inputs = [("ETHERNET1", outputs[f"{element}.{a}"]) for a in axes]
    if element == "RKorr":
        params = [(f"LowerLim{a}", -v) for a, v in zip("XYZ", limits[:3], strict=True)]
        params += [(f"UpperLim{a}", v) for a, v in zip("XYZ", limits[:3], strict=True)]
        params += [("MaxRotAngle", max(limits[3:])), ("RefCorrSys", "#BASE")]
        _object(root, "POSCORR", 27, "POSCORR1", params, correction_inputs)
    else:
        params = [(f"LowerLim{a}", -v) for a, v in zip(axes, limits, strict=True)]
        params += [(f"UpperLim{a}", v) for a, v in zip(axes, limits, strict=True)]
        _object(root, "AXISCORR", 33, "AXISCORR1", params, correction_inputs)
    _object(
        root,
        "MAP2SEN_PINT",
        16,
        "MAP2SEN_PINT1",
        [("Index", STATUS_PINT)],
        [("ETHERNET1", outputs["DiO"])],
    )
    if movecorr_stop(rsi):
        _object(
            root,
            "STOP",
            18,
            "STOP1",
            [("Mode", MOVECORR_STOP_MODE)],
            [("ETHERNET1", outputs["Stop"])],
        )
    ET.indent(root)
    note = (
        "<!-- generated by vsd export-robot-config: the signal flow vsd expects; open it in "
        "RSIVisual (RSI 3.x) or rebuild it in WorkVisual's RSI editor (RSI 4.x, .rsix) -->\n"
    )
    return (
        '<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n'
        + note
        + ET.tostring(root, encoding="unicode")
        + "\n"
    )
