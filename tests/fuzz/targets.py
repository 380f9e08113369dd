"""Every fuzz target by name: module and function under ``tests.fuzz``. A target takes the
fuzzer's bytes and raises nothing but an ``AssertionError`` for a broken invariant — the
documented error type of each entry point is caught inside it, anything else escapes."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

CORPUS = Path(__file__).parent / "corpus"

TARGETS = {
    "rsi_telegram": "fuzz_rsi:telegram",
    "rsi_framer": "fuzz_rsi:framer",
    "rsi_endpoint": "fuzz_rsi:endpoint",
    "serial3964_engine": "fuzz_3964r:engine",
    "serial3964_telegram": "fuzz_3964r:telegram",
    "optoncdt_ild1402": "fuzz_optoncdt:ild1402",
    "optoncdt_ild1320": "fuzz_optoncdt:ild1320",
    "gocator_data": "fuzz_gocator:data",
    "gocator_control": "fuzz_gocator:control",
    "gvcp": "fuzz_gige:gvcp_packets",
    "gvsp_assembly": "fuzz_gige:gvsp_assembly",
    "genicam": "fuzz_gige:genicam_xml",
    "config": "fuzz_files:config",
    "trace_csv": "fuzz_files:trace_csv",
    "model_store": "fuzz_files:model_store",
    "operator_line": "fuzz_files:operator_line",
}


def load(name: str) -> Callable[[bytes], None]:
    module, function = TARGETS[name].split(":")
    return getattr(importlib.import_module(f"tests.fuzz.{module}"), function)
