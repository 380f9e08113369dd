"""A camera's GenICam XML through GenApi in a child process first. GenApi is C++: some
files crash the process that loads them (segmentation fault), and the static check in
``drivers.gige.genapi_check`` knows only the crashes found so far. The child loads the
file, connects a port that reads zeros and reads every node; if it dies or hangs, the file
is refused with ``GenICamError`` and the driver falls back to its own resolver. Files that
passed are remembered (by digest), so a reconnect does not start the child again.

Errors: ``probe`` raises only ``GenICamError``.

Run as a script (``python -I genapi_probe.py``, the XML on stdin) it is that child.
"""

from __future__ import annotations

import contextlib
import hashlib
import signal
import subprocess
import sys
from collections import OrderedDict

PROBE_TIMEOUT = 60.0  # s: a real camera's file loads in well under a second
MEMORY_LIMIT = 4 << 30  # bytes of address space the child may map
REMEMBERED = 32  # digests of files that passed
_passed: OrderedDict[bytes, None] = OrderedDict()


def probe(xml: str) -> None:
    """Refuse a file on which GenApi crashes or hangs (tried in a child process)."""
    from drivers.gige.genicam import GenICamError

    digest = hashlib.sha256(xml.encode("utf-8", "surrogatepass")).digest()
    if digest in _passed:
        return
    try:
        done = subprocess.run(
            [sys.executable, "-I", __file__],
            input=xml.encode("utf-8", "surrogatepass"),
            capture_output=True,
            timeout=PROBE_TIMEOUT,
        )
    except subprocess.TimeoutExpired:
        raise GenICamError(f"GenApi did not load the camera's XML in {PROBE_TIMEOUT:g} s") from None
    except OSError as exc:
        raise GenICamError(f"cannot start the GenApi probe: {exc}") from None
    if done.returncode != 0:
        if done.returncode < 0:
            how = signal.Signals(-done.returncode).name
        else:
            lines = done.stderr.decode(errors="replace").strip().splitlines()
            how = f"exit {done.returncode}: {lines[-1][:200] if lines else ''}"
        raise GenICamError(f"GenApi crashed on the camera's XML ({how}): refused")
    _passed[digest] = None
    while len(_passed) > REMEMBERED:
        _passed.popitem(last=False)


def _child() -> None:
    """Load, connect and read everything; Python-level errors are the parent's to
    report (it loads the file itself), so only a crash or a hang ends this abnormally."""
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    from genicam import genapi

    # genicam ships no type information: its port base class is Any to mypy
    class Zeros(genapi.AbstractPort):  # type: ignore[misc]
        def get_access_mode(self) -> object:  # an EAccessMode
            return genapi.EAccessMode.RO

        def read(self, address: int, length: int) -> bytes:
            return bytes(length)

        def write(self, address: int, value: bytes) -> None:
            pass

    xml = sys.stdin.buffer.read().decode("utf-8", "surrogatepass")
    nodes = genapi.NodeMap()
    # GenApi's refusals raise: the parent reports them (it loads the file itself)
    with contextlib.suppress(Exception):
        nodes.load_xml_from_string(xml)
        port = Zeros()
        nodes.connect(port, "Device")
        for node in nodes.nodes:
            for attribute in ("value", "min", "max", "inc", "symbolics"):
                with contextlib.suppress(Exception):
                    getattr(node, attribute)


if __name__ == "__main__":
    _child()
