"""Imports point down (issue 18 part 4): drivers ← vsd core (trace, identification,
hysteresis, evaluation, control law, config …) ← daemon (vsd.daemon) ← ops, CLI and
commissioning; simulators use vsd, vsd does not use simulators except lazily (inside a
function) from the CLI. Parsed from the source, nothing imported."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DAEMON = {"daemon"}
TOP = {"ops", "cli", "commissioning"}
# nothing points up any more (issue 18 part 4); keep it so
KNOWN: set[tuple[str, str]] = set()


def layer(module: str) -> int | None:
    """0 drivers, 1 vsd core, 2 daemon, 3 ops/CLI, 9 simulators; None: outside the project."""
    parts = module.split(".")
    if parts[0] == "drivers":
        return 0
    if parts[0] == "simulators":
        return 9
    if parts[0] != "vsd":
        return None
    if len(parts) == 1:
        return 3  # `vsd` itself: the package's entry
    return 2 if parts[1] in DAEMON else 3 if parts[1] in TOP else 1


def imports(path: Path) -> list[tuple[str, bool]]:
    """(imported module, at module level?) of one file; relative imports stay inside."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.col_offset == 0) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.module, node.col_offset == 0))
    return found


def violations() -> set[tuple[str, str]]:
    out = set()
    for package in ("vsd", "drivers"):
        for path in sorted((ROOT / package).rglob("*.py")):
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(
                ".__init__"
            )
            out |= {(module, t) for t, top in imports(path) if points_up(module, t, top)}
    return out


def points_up(module: str, target: str, top_level: bool) -> bool:
    here, there = layer(module), layer(target)
    if here is None or there is None or there <= here:
        return False
    return not (there == 9 and module.startswith("vsd.cli.") and not top_level)


def test_imports_point_down():
    new = violations() - KNOWN
    assert not new, f"imports that point up (drivers ← core ← daemon ← ops/cli): {sorted(new)}"


def test_what_points_up_and_what_does_not(tmp_path):
    assert points_up("drivers.gige.camera", "vsd.trace", True)
    assert points_up("vsd.identification.methods", "vsd.daemon.jobs", False)
    assert points_up("vsd.daemon.cell", "vsd.cli.main", True)
    assert points_up("vsd.daemon.cell", "simulators.cell_hardware", False)  # lazy, not CLI
    assert points_up("vsd.cli.simulate", "simulators.cell_hardware", True)
    assert not points_up("vsd.cli.simulate", "simulators.cell_hardware", False)  # lazy CLI
    assert not points_up("vsd.daemon.cell", "vsd.config", True)
    assert not points_up("simulators.rsi_robot", "vsd.daemon.rsi_jobs", True)
    source = tmp_path / "m.py"
    source.write_text("import numpy\nfrom vsd.cli import main\ndef f():\n    import simulators\n")
    assert imports(source) == [("numpy", True), ("vsd.cli", True), ("simulators", False)]
