"""The GenICam XML of the simulated camera: the SFNC features a GigE Vision client needs
(Aravis' arv-camera-test, our driver, GenApi) over the simulator's registers.

Image format (Width, Height, OffsetX/Y with limits and increments, SensorWidth/Height,
WidthMax/HeightMax, PixelFormat), acquisition (AcquisitionMode, AcquisitionStart/Stop,
TriggerSelector/Mode/Source, TriggerSoftware, ExposureTime as a FloatReg, Gain through a
Converter of GainRaw), transport (PayloadSize as an IntSwissKnife, GevSCPSPacketSize as a
masked bootstrap register, GevSCPD, GevSCPHostPort, GevSCDA, GevHeartbeatTimeout,
GevTimestampTickFrequency, TLParamsLocked), the timestamp latch (GevTimestampControlLatch /
Reset and GevTimestampValue, SFNC's TimestampLatch / Reset and TimestampLatchValue; left out
for a camera without it) and the device strings.
"""

from __future__ import annotations

from drivers.gige import gvcp, pixels

XML_ADDRESS = 0x100000
REG = {
    "Width": 0x20000,
    "Height": 0x20004,
    "PixelFormat": 0x20008,
    "OffsetX": 0x2000C,
    "OffsetY": 0x20010,
    "ExposureTime": 0x20014,  # IEEE 754 single, big-endian, µs
    "Acquisition": 0x20018,  # 1 start, 0 stop
    "TriggerMode": 0x2001C,
    "SensorWidth": 0x20020,
    "SensorHeight": 0x20024,
    "AcquisitionMode": 0x20028,
    "TriggerSoftware": 0x2002C,
    "TriggerSource": 0x20030,
    "GainRaw": 0x20034,  # tenths of a dB
    "TriggerSelector": 0x20038,
    "TLParamsLocked": 0x2003C,
}
READ_ONLY = ("SensorWidth", "SensorHeight")
WIDTH_INC, HEIGHT_INC = 4, 2
CONTINUOUS, SINGLE_FRAME, MULTI_FRAME = 1, 2, 3
FRAME_START = 0
TRIGGER_SOFTWARE = 0


def _reg(name: str, address: int, access: str, length: int = 4, kind: str = "IntReg") -> str:
    return (
        f'<{kind} Name="{name}" NameSpace="Custom"><Address>{address:#x}</Address>'
        f"<Length>{length}</Length><AccessMode>{access}</AccessMode><pPort>Device</pPort>"
        + ("<Sign>Unsigned</Sign>" if kind == "IntReg" else "")
        + f"<Endianess>BigEndian</Endianess></{kind}>"
    )


def _integer(name: str, access: str = "RW", limits: str = "") -> str:
    return (
        f'<Integer Name="{name}" NameSpace="Standard"><pValue>{name}Reg</pValue>{limits}'
        f"</Integer>" + _reg(f"{name}Reg", REG[name], access)
    )


def _enumeration(name: str, entries: dict[str, int], address: int) -> str:
    body = "".join(
        f'<EnumEntry Name="{entry}" NameSpace="Standard"><Value>{value}</Value></EnumEntry>'
        for entry, value in entries.items()
    )
    return (
        f'<Enumeration Name="{name}" NameSpace="Standard">{body}<pValue>{name}Reg</pValue>'
        f"</Enumeration>" + _reg(f"{name}Reg", address, "RW")
    )


def _command(name: str, register: str, value: int) -> str:
    return (
        f'<Command Name="{name}" NameSpace="Standard"><pValue>{register}</pValue>'
        f"<CommandValue>{value}</CommandValue></Command>"
    )


def _string(name: str, address: int, length: int) -> str:
    return (
        f'<StringReg Name="{name}" NameSpace="Standard"><Address>{address:#x}</Address>'
        f"<Length>{length}</Length><AccessMode>RO</AccessMode><pPort>Device</pPort>"
        "</StringReg>"
    )


def _category(name: str, features: list[str]) -> str:
    body = "".join(f"<pFeature>{f}</pFeature>" for f in features)
    return f'<Category Name="{name}" NameSpace="Standard">{body}</Category>'


def _bootstrap(name: str, address: int, access: str, lsb: int = 31, msb: int = 0) -> str:
    """A transport-layer feature on a bootstrap register (bits numbered from the MSB, as
    GenICam does for big-endian registers)."""
    masked = (lsb, msb) != (31, 0)
    kind = "MaskedIntReg" if masked else "IntReg"
    bits = f"<LSB>{lsb}</LSB><MSB>{msb}</MSB>" if masked else ""
    return (
        f'<{kind} Name="{name}" NameSpace="Standard"><Address>{address:#x}</Address>'
        f"<Length>4</Length><AccessMode>{access}</AccessMode><pPort>Device</pPort>{bits}"
        f"<Sign>Unsigned</Sign><Endianess>BigEndian</Endianess></{kind}>"
    )


ROOT = {
    "DeviceControl": [
        "DeviceVendorName",
        "DeviceModelName",
        "DeviceVersion",
        "DeviceID",
    ],
    "ImageFormatControl": [
        "SensorWidth",
        "SensorHeight",
        "WidthMax",
        "HeightMax",
        "Width",
        "Height",
        "OffsetX",
        "OffsetY",
        "PixelFormat",
    ],
    "AcquisitionControl": [
        "AcquisitionMode",
        "AcquisitionStart",
        "AcquisitionStop",
        "TriggerSelector",
        "TriggerMode",
        "TriggerSource",
        "TriggerSoftware",
        "ExposureTime",
    ],
    "AnalogControl": ["Gain", "GainRaw"],
    "TransportLayerControl": [
        "PayloadSize",
        "GevSCPSPacketSize",
        "GevSCPD",
        "GevSCPHostPort",
        "GevSCDA",
        "GevHeartbeatTimeout",
        "GevTimestampTickFrequency",
        "TLParamsLocked",
    ],
}
# the timestamp latch: the GigE Vision bootstrap names (GevTimestampControlLatch/Reset,
# GevTimestampValue as its two words) and SFNC's (TimestampLatch, TimestampLatchValue as
# one 8-byte register), on the same bootstrap registers
LATCH_FEATURES = [
    "GevTimestampControlLatch",
    "GevTimestampControlReset",
    "GevTimestampValue",
    "TimestampLatch",
    "TimestampReset",
    "TimestampLatchValue",
]


def _latch() -> list[str]:
    return [
        _command("GevTimestampControlLatch", "GevTimestampControlReg", gvcp.TIMESTAMP_LATCH),
        _command("GevTimestampControlReset", "GevTimestampControlReg", gvcp.TIMESTAMP_RESET),
        _command("TimestampLatch", "GevTimestampControlReg", gvcp.TIMESTAMP_LATCH),
        _command("TimestampReset", "GevTimestampControlReg", gvcp.TIMESTAMP_RESET),
        _bootstrap("GevTimestampControlReg", gvcp.TIMESTAMP_CONTROL, "WO"),
        '<Integer Name="GevTimestampValue" NameSpace="Standard"><pValue>GevTimestampValueCalc'
        "</pValue></Integer>"
        '<IntSwissKnife Name="GevTimestampValueCalc" NameSpace="Custom"><pVariable Name="H">'
        'GevTimestampValueHigh</pVariable><pVariable Name="L">GevTimestampValueLow</pVariable>'
        "<Formula>(H &lt;&lt; 32) | L</Formula></IntSwissKnife>",
        _bootstrap("GevTimestampValueHigh", gvcp.TIMESTAMP_HIGH, "RO"),
        _bootstrap("GevTimestampValueLow", gvcp.TIMESTAMP_LOW, "RO"),
        '<Integer Name="TimestampLatchValue" NameSpace="Standard"><pValue>TimestampLatchValueReg'
        "</pValue></Integer>"
        '<IntReg Name="TimestampLatchValueReg" NameSpace="Custom"><Address>'
        f"{gvcp.TIMESTAMP_HIGH:#x}</Address><Length>8</Length><AccessMode>RO</AccessMode>"
        "<pPort>Device</pPort><Sign>Unsigned</Sign><Endianess>BigEndian</Endianess></IntReg>",
    ]


def camera_xml(latch: bool = True) -> bytes:
    """The camera's XML; without ``latch``, one of a camera without the timestamp latch."""
    formats = {f.name: f.code for f in pixels.FORMATS.values()}
    root = dict(ROOT)
    if latch:
        root["TransportLayerControl"] = ROOT["TransportLayerControl"] + LATCH_FEATURES
    parts = [
        _category("Root", list(root)),
        *(_category(name, features) for name, features in root.items()),
        _string("DeviceVendorName", gvcp.MANUFACTURER, 32),
        _string("DeviceModelName", gvcp.MODEL, 32),
        _string("DeviceVersion", gvcp.DEVICE_VERSION, 32),
        _string("DeviceID", gvcp.SERIAL, 16),
        _integer("SensorWidth", "RO"),
        _integer("SensorHeight", "RO"),
        # the largest image at the current offset (over the registers, not the features:
        # Width's maximum depends on OffsetX's value and OffsetX's on Width's, no cycle)
        '<IntSwissKnife Name="WidthMax" NameSpace="Standard"><pVariable Name="S">'
        'SensorWidth</pVariable><pVariable Name="O">OffsetXReg</pVariable>'
        "<Formula>S - O</Formula></IntSwissKnife>",
        '<IntSwissKnife Name="HeightMax" NameSpace="Standard"><pVariable Name="S">'
        'SensorHeight</pVariable><pVariable Name="O">OffsetYReg</pVariable>'
        "<Formula>S - O</Formula></IntSwissKnife>",
        _integer(
            "Width", limits=f"<Min>{WIDTH_INC}</Min><pMax>WidthMax</pMax><Inc>{WIDTH_INC}</Inc>"
        ),
        _integer(
            "Height", limits=f"<Min>{HEIGHT_INC}</Min><pMax>HeightMax</pMax><Inc>{HEIGHT_INC}</Inc>"
        ),
        _integer("OffsetX", limits=f"<Min>0</Min><pMax>OffsetXMax</pMax><Inc>{WIDTH_INC}</Inc>"),
        _integer("OffsetY", limits=f"<Min>0</Min><pMax>OffsetYMax</pMax><Inc>{HEIGHT_INC}</Inc>"),
        '<IntSwissKnife Name="OffsetXMax" NameSpace="Custom"><pVariable Name="S">SensorWidth'
        '</pVariable><pVariable Name="W">WidthReg</pVariable><Formula>S - W</Formula>'
        "</IntSwissKnife>",
        '<IntSwissKnife Name="OffsetYMax" NameSpace="Custom"><pVariable Name="S">SensorHeight'
        '</pVariable><pVariable Name="H">HeightReg</pVariable><Formula>S - H</Formula>'
        "</IntSwissKnife>",
        _enumeration("PixelFormat", formats, REG["PixelFormat"]),
        # bits per pixel on the wire are PFNC's bits 16…23 of the format code
        '<IntSwissKnife Name="PayloadSize" NameSpace="Standard"><pVariable Name="W">Width'
        '</pVariable><pVariable Name="H">Height</pVariable><pVariable Name="F">PixelFormat'
        "</pVariable><Formula>(W * H * ((F &gt;&gt; 16) &amp; 255) + 7) / 8</Formula>"
        "</IntSwissKnife>",
        _enumeration(
            "AcquisitionMode",
            {"Continuous": CONTINUOUS, "SingleFrame": SINGLE_FRAME, "MultiFrame": MULTI_FRAME},
            REG["AcquisitionMode"],
        ),
        _command("AcquisitionStart", "AcquisitionReg", 1),
        _command("AcquisitionStop", "AcquisitionReg", 0),
        _reg("AcquisitionReg", REG["Acquisition"], "WO"),
        _enumeration("TriggerSelector", {"FrameStart": FRAME_START}, REG["TriggerSelector"]),
        _enumeration("TriggerMode", {"Off": 0, "On": 1}, REG["TriggerMode"]),
        _enumeration("TriggerSource", {"Software": TRIGGER_SOFTWARE}, REG["TriggerSource"]),
        _command("TriggerSoftware", "TriggerSoftwareReg", 1),
        _reg("TriggerSoftwareReg", REG["TriggerSoftware"], "WO"),
        '<Float Name="ExposureTime" NameSpace="Standard"><pValue>ExposureTimeReg</pValue>'
        "<Min>10</Min><Max>1000000</Max><Unit>us</Unit></Float>",
        _reg("ExposureTimeReg", REG["ExposureTime"], "RW", kind="FloatReg"),
        '<Converter Name="Gain" NameSpace="Standard"><FormulaTo>FROM * 10</FormulaTo>'
        "<FormulaFrom>TO / 10</FormulaFrom><pValue>GainRaw</pValue><Slope>Increasing</Slope>"
        "</Converter>",
        _integer("GainRaw", limits="<Min>0</Min><Max>240</Max>"),
        _bootstrap("GevSCPSPacketSize", gvcp.SCPS0, "RW", lsb=31, msb=16),
        _bootstrap("GevSCPD", gvcp.SCPD0, "RW"),
        _bootstrap("GevSCPHostPort", gvcp.SCP0, "RW", lsb=31, msb=16),
        _bootstrap("GevSCDA", gvcp.SCDA0, "RW"),
        _bootstrap("GevHeartbeatTimeout", gvcp.HEARTBEAT_TIMEOUT, "RW"),
        '<IntReg Name="GevTimestampTickFrequency" NameSpace="Standard"><Address>'
        f"{gvcp.TICK_HIGH:#x}</Address><Length>8</Length><AccessMode>RO</AccessMode>"
        "<pPort>Device</pPort><Sign>Unsigned</Sign><Endianess>BigEndian</Endianess></IntReg>",
        _integer("TLParamsLocked", limits="<Min>0</Min><Max>1</Max>"),
        *(_latch() if latch else []),
        '<Port Name="Device" NameSpace="Standard"/>',
    ]
    return (
        '<?xml version="1.0" encoding="utf-8"?>'
        '<RegisterDescription ModelName="vsdSimulatedCamera" VendorName="vsd" '
        'StandardNameSpace="GEV" SchemaMajorVersion="1" SchemaMinorVersion="1" '
        'SchemaSubMinorVersion="0" MajorVersion="1" MinorVersion="1" SubMinorVersion="0" '
        'ToolTip="vsd camera simulator" ProductGuid="5b0c8c1e-3e0c-4a43-9b7a-1d8c33f2a101" '
        'VersionGuid="0c9b7d4e-8f0a-4f7e-bd2e-6c1f0e5a7b22" '
        'xmlns="http://www.genicam.org/GenApi/Version_1_1">'
        + "".join(parts)
        + "</RegisterDescription>"
    ).encode()


XML = camera_xml()
XML_WITHOUT_LATCH = camera_xml(latch=False)
