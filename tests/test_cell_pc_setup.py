"""The cell PC setup: the install script in a scratch root, and the syntax and values of
the udev rules, sysctl settings, network files and systemd drop-in it installs."""

from __future__ import annotations

import configparser
import ipaddress
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from drivers.gige.camera import RECEIVE_BUFFER as GIGE_BUFFER
from drivers.kuka_rsi.server import RECEIVE_BUFFER as RSI_BUFFER
from vsd.cli.main import build_parser
from vsd.config import load_config

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "etc" / "install.sh"
GUIDE = REPO / "docs" / "cell-pc-setup.md"


def _install(root: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(INSTALL), "--root", str(root), "--no-venv", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_the_install_script_puts_every_file_in_a_scratch_root(tmp_path):
    root = tmp_path / "root"
    done = _install(root)
    assert done.returncode == 0, done.stderr
    installed = sorted("/" + str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert installed == sorted(
        [
            "/etc/systemd/system/vsd.service",
            "/etc/udev/rules.d/99-vsd-serial.rules",
            "/etc/sysctl.d/60-vsd.conf",
            "/etc/vsd/cell.yaml",
            "/usr/share/doc/vsd/README.md",
            "/usr/share/doc/vsd/cell-pc-setup.md",
            "/usr/share/doc/vsd/20-vsd-camera.network",
            "/usr/share/doc/vsd/20-vsd-robot.network",
            "/usr/share/doc/vsd/grafana-dashboard.json",
            "/usr/share/doc/vsd/vsd-realtime.conf",
        ]
        # the users' documents keep their place beside README.md (its links work there)
        + [
            f"/usr/share/doc/vsd/docs/{name}"
            for name in ("architecture.md", "trace-csv.md", "cli-json.md")
        ]
        + [
            f"/usr/share/doc/vsd/{p.relative_to(REPO)}"
            for p in (REPO / "docs" / "protocols").glob("*.md")
        ]
    )
    assert "nothing reloaded or started" in done.stdout
    cell = root / "etc/vsd/cell.yaml"
    assert cell.stat().st_mode & 0o777 == 0o640  # the cell file may name addresses: not world
    assert load_config(cell).cell.name
    # a second run keeps the engineer's edited cell file
    cell.write_text(cell.read_text().replace("door-left-3", "door-left-4"))
    again = _install(root)
    assert again.returncode == 0 and "kept: it exists" in again.stdout
    assert load_config(cell).cell.name == "door-left-4"
    assert _install(root, "--bogus").returncode == 2
    assert _install(root, "--cell", str(tmp_path / "missing.yaml")).returncode == 2


@pytest.mark.skipif(not shutil.which("systemd-analyze"), reason="systemd-analyze not installed")
def test_the_installed_unit_and_its_realtime_drop_in_verify(tmp_path):
    root = tmp_path / "root"
    assert _install(root).returncode == 0
    unit = root / "etc/systemd/system/vsd.service"
    drop_in = unit.parent / "vsd.service.d" / "realtime.conf"
    drop_in.parent.mkdir()
    shutil.copy(root / "usr/share/doc/vsd/vsd-realtime.conf", drop_in)
    verify = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)], capture_output=True, text=True
    )
    problems = [
        line
        for line in (verify.stdout + verify.stderr).splitlines()
        if line.strip() and "is not executable" not in line  # /opt/vsd is not in the scratch
    ]
    assert not problems, problems


def _sysctl(path: Path) -> dict[str, str]:
    values = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        key, sep, value = line.partition("=")
        assert sep, f"{path.name}:{number}: not key = value"
        key, value = key.strip(), value.strip()
        assert re.fullmatch(r"[a-z0-9_]+(\.[a-z0-9_]+)+", key), f"{path.name}:{number}: {key}"
        assert key not in values, f"{path.name}:{number}: {key} twice"
        values[key] = value
    return values


def test_the_sysctl_settings_are_known_keys_with_values_vsd_needs():
    values = _sysctl(REPO / "etc/sysctl.d/60-vsd.conf")
    proc = Path("/proc/sys")
    for key, value in values.items():
        assert value.isdigit(), f"{key} = {value}"
        if (proc / "net").exists():  # the kernel knows every key (no typo lands silently)
            assert (proc / key.replace(".", "/")).exists(), key
    # the buffers vsd asks for fit under the cap
    assert int(values["net.core.rmem_max"]) >= max(GIGE_BUFFER, RSI_BUFFER)
    assert values["net.ipv4.conf.all.rp_filter"] == "2"  # loose: camera discovery answers


UDEV_MATCH = {"SUBSYSTEM", "ACTION", "KERNEL", "ENV", "ATTRS", "ATTR", "DRIVERS", "SUBSYSTEMS"}
UDEV_ASSIGN = {"GROUP", "MODE", "SYMLINK", "OWNER", "ATTR", "ENV", "RUN", "TAG"}
UDEV_TOKEN = re.compile(r'\s*([A-Z]+)(\{[A-Za-z0-9_/]+\})?\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*')


def _udev_rules(path: Path) -> list[list[tuple]]:
    rules = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens = []
        for part in line.split(","):
            found = UDEV_TOKEN.fullmatch(part)
            assert found, f"{path.name}:{number}: cannot read {part!r}"
            key, attribute, op, value = found.groups()
            if op in ("==", "!="):
                assert key in UDEV_MATCH, f"{path.name}:{number}: {key} cannot be matched"
            else:
                assert key in UDEV_ASSIGN, f"{path.name}:{number}: {key} cannot be assigned"
            if key in ("ENV", "ATTR", "ATTRS"):
                assert attribute, f"{path.name}:{number}: {key} needs {{name}}"
            tokens.append((key, attribute, op, value))
        assert any(op in ("==", "!=") for _, _, op, _ in tokens), f"line {number}: no match"
        assert any(op not in ("==", "!=") for _, _, op, _ in tokens), f"line {number}: no effect"
        rules.append(tokens)
    return rules


def test_the_udev_rules_read_and_name_adapters_by_serial_number():
    path = REPO / "etc/udev/99-vsd-serial.rules"
    rules = _udev_rules(path)
    assigned = {(k, v) for rule in rules for k, _, op, v in rule if op not in ("==", "!=")}
    assert ("GROUP", "dialout") in assigned and ("MODE", "0660") in assigned
    named = [rule for rule in rules if any(k == "SYMLINK" for k, *_ in rule)]
    assert len(named) >= 3
    for rule in named:
        keys = {(k, a) for k, a, op, _ in rule if op == "=="}
        assert ("ENV", "{ID_SERIAL_SHORT}") in keys  # by serial number, not by port order
        link = next(v for k, _, _, v in rule if k == "SYMLINK")
        assert re.fullmatch(r"vsd/[a-z0-9_]+", link)
    udevadm = shutil.which("udevadm")
    if (
        udevadm
        and "verify" in subprocess.run([udevadm, "--help"], capture_output=True, text=True).stdout
    ):
        done = subprocess.run([udevadm, "verify", str(path)], capture_output=True, text=True)
        assert done.returncode == 0, done.stdout + done.stderr


def _network(name: str) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=True, interpolation=None)
    parser.optionxform = str  # systemd keys are case-sensitive
    parser.read_string((REPO / "etc/network" / name).read_text())
    return parser


def test_the_network_files_set_jumbo_frames_and_match_the_example_cell():
    camera = _network("20-vsd-camera.network")
    assert camera["Link"]["MTUBytes"] == "9000"
    assert camera["Network"]["IPv4ReversePathFilter"] == "loose"
    robot = _network("20-vsd-robot.network")
    for parser in (camera, robot):
        assert set(parser.sections()) == {"Match", "Link", "Network"} and parser["Match"]["Name"]
        ipaddress.ip_interface(parser["Network"]["Address"])
    # the robot interface's address is the example cell's pc_address, on the robot's subnet
    rsi = load_config(REPO / "etc/cell-example.yaml").robot.rsi
    interface = ipaddress.ip_interface(robot["Network"]["Address"])
    assert str(interface.ip) == rsi.pc_address
    assert ipaddress.ip_address(rsi.robot_address) in interface.network
    cameras = list(load_config(REPO / "etc/cell-example.yaml").sensors.values())
    camera_net = ipaddress.ip_interface(camera["Network"]["Address"]).network
    assert any(s.kind == "gige" and ipaddress.ip_address(s.host) in camera_net for s in cameras)


def test_the_setup_guide_names_every_installed_file_and_only_real_commands(tmp_path):
    guide = GUIDE.read_text()
    root = tmp_path / "root"
    assert _install(root).returncode == 0
    for path in root.rglob("*"):
        if path.is_file():
            assert path.name in guide or path.name in ("README.md", GUIDE.name), path.name
    commands = set(build_parser()._subparsers._group_actions[0].choices)
    used = set(re.findall(r"/opt/vsd/bin/vsd ([a-z-]+)", guide))
    assert used and used <= commands, used - commands


def test_what_the_commands_read_at_run_time_is_shipped_in_the_package():
    """`etc/install.sh` installs vsd with pip (not from the checkout): the simulated cell's
    YAML, the 3964R KRL files and the KRL templates must be package data."""
    import fnmatch
    import tomllib

    import vsd
    from simulators.simulated_cell import CONFIG
    from vsd.commissioning.export import KRL_DIR

    package = Path(vsd.__file__).parent
    globs = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["vsd"]
    needed = [CONFIG, *KRL_DIR.iterdir(), *(package / "commissioning" / "templates").iterdir()]
    for path in needed:
        relative = str(path.relative_to(package))  # inside the package, not the checkout
        assert any(fnmatch.fnmatch(relative, g) for g in globs), relative
    # the paths in etc/ that the README names lead to the same files
    assert (REPO / "etc/cell-simulated.yaml").resolve() == CONFIG.resolve()
    assert (REPO / "etc/krl/vsd_3964r.src").resolve() == (KRL_DIR / "vsd_3964r.src").resolve()
