"""The cell configuration (YAML): loaded once into a frozen, typed ``CellConfig`` and
validated completely, every problem reported with file, line, key path and what is
allowed. Unknown keys, NaN and infinity, keys given twice and YAML 1.1's traps
(``parity: no`` read as false, ``timeout: 1:30`` read as 90) are refused.

``load_config(path)`` returns the ``CellConfig``; ``vsd check-config FILE`` prints the
verdict; ``vsd config-schema`` prints its JSON Schema (shipped as etc/cell.schema.json).
"""

from __future__ import annotations

import ipaddress
from typing import Any

from vsd.config.combination import parse_combination
from vsd.config.errors import ConfigError
from vsd.config.loader import load_config
from vsd.config.models import (
    DOFS,
    JOB_INPUT,
    CellConfig,
    CellSection,
    ControlConfig,
    DofsConfig,
    GigeConfig,
    GocatorConfig,
    IdentificationConfig,
    MetricsConfig,
    OperatorConfig,
    OptoNcdtConfig,
    RobotConfig,
    RsiLinkConfig,
    SensorConfig,
    SerialLinkConfig,
    SignalConfig,
    StorageConfig,
    TrainingConfig,
    control_mode,
)


def is_ipv4(text: str) -> bool:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        return False
    return True


def json_schema() -> dict[str, Any]:
    """The JSON Schema of a cell file (what an editor checks while it is typed)."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        **CellConfig.model_json_schema(),
    }


__all__ = [
    "DOFS",
    "JOB_INPUT",
    "CellConfig",
    "CellSection",
    "ConfigError",
    "ControlConfig",
    "DofsConfig",
    "GigeConfig",
    "GocatorConfig",
    "IdentificationConfig",
    "MetricsConfig",
    "OperatorConfig",
    "OptoNcdtConfig",
    "RobotConfig",
    "RsiLinkConfig",
    "SensorConfig",
    "SerialLinkConfig",
    "SignalConfig",
    "StorageConfig",
    "TrainingConfig",
    "control_mode",
    "is_ipv4",
    "json_schema",
    "load_config",
    "parse_combination",
]
