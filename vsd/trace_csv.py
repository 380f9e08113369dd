"""Trace CSV reader and writer (``docs/trace-csv.md``).

The reader is strict: every malformed file gets a :class:`TraceFormatError` that names the
line (1-based) and, where one is to blame, the column. It never returns a half-read trace.
"""

from __future__ import annotations

import codecs
import io
import math
import os
import re
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO

import numpy as np

from vsd.trace import NOMINAL, Step, Trace

FORMAT_VERSION = 1
_VERSION_LINE = re.compile(r"^#\s*vsd\s+trace\s+(\S+)\s*$")
_METADATA_WORD = re.compile(r"^([A-Za-z_][A-Za-z0-9_.-]*)=(.*)$")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.:-]*$")
MISSING_WORDS = frozenset({"", "nan", "NaN", "NAN"})


class TraceFormatError(ValueError):
    """A trace file is malformed; names the place (file, line, column) and the problem."""

    def __init__(
        self, problem: str, *, line: int, column: str | None = None, source: str = "<trace>"
    ):
        self.problem = problem
        self.line = line
        self.column = column
        self.source = source
        where = f"{source}:{line}"
        if column is not None:
            where += f": column {column}"
        super().__init__(f"{where}: {problem}")


def read_trace(path: str | os.PathLike) -> Trace:
    """Read a trace CSV file."""
    path = Path(path)
    with path.open("rb") as handle:
        fast = _read_fast(handle, str(path), path)
    if fast is not None:
        return fast
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TraceFormatError(
            f"not UTF-8 text (byte {exc.start})", line=1, source=str(path)
        ) from None
    return _Parser(str(path)).parse(text.split("\n"))


def parse_trace(text: str, source: str = "<trace>") -> Trace:
    """Parse the text of a trace CSV file."""
    text = text.removeprefix("\ufeff")
    fast = _read_fast(io.BytesIO(text.encode("utf-8", "surrogatepass")), source)
    return fast if fast is not None else _Parser(source).parse(text.split("\n"))


# -- the fast path ------------------------------------------------------------------------

_BLOCK = 1 << 20  # bytes converted at once: big enough for numpy, small beside the data
_NOT_N_OR_CR = bytes(b for b in range(256) if b not in b"nN\r")
_NUMBER_BYTES = b"0123456789.eE+-,\n"  # all a body may hold once step names are codes


def _read_fast(handle: BinaryIO, source: str, path: Path | None = None) -> Trace | None:
    """The trace, or None when anything is unusual (the strict reader then decides).

    A file is first given to numpy's reader whole (the step names through a table);
    one with empty fields, or anything numpy refuses, is converted a block at a time."""
    preamble = []
    while True:
        raw = handle.readline()
        if not raw:
            return None
        if not preamble:
            raw = raw.removeprefix(codecs.BOM_UTF8)
        try:
            line = raw.decode("utf-8")
        except UnicodeDecodeError:
            return None
        preamble.append(line.rstrip("\n"))
        if line.strip() and not line.strip().startswith("#"):
            break
    parser = _Parser(source)
    try:
        header, dofs, signals, dof_cols, sig_cols = parser.head(preamble)
    except TraceFormatError:
        return None
    body = handle.tell()
    whole = None if path is None else _whole_file(handle, path, len(preamble), dofs, header)
    if whole is not None:
        return _trace_of(*whole, dofs, signals, dof_cols, sig_cols, parser.metadata)
    handle.seek(body)
    end = handle.seek(0, os.SEEK_END)
    handle.seek(body)
    # rows can be no shorter than one character per field: an upper bound whose unused
    # tail numpy never touches (no memory is resident for it)
    capacity = (end - body) // (2 * len(header) - 1) + 2
    names = [NOMINAL.encode(), *(d.encode() for d in dofs)]
    values = np.empty((capacity, len(header)))
    codes = np.empty(capacity, np.int8)
    filled, carry = 0, b""
    while True:
        block = handle.read(_BLOCK)
        cut = block.rfind(b"\n") + 1 if block else 0
        if block and cut == 0:  # no line ends in this block
            carry += block
            continue
        data = b"".join((carry, memoryview(block)[:cut]))  # one copy
        carry = block[cut:] if block else b""
        converted = _convert(data, names, len(header))
        if converted is None:
            return None
        step_codes, rows = converted
        values[filled : filled + len(rows)] = rows
        codes[filled : filled + len(rows)] = step_codes
        filled += len(rows)
        if not block:
            break
    return _trace_of(
        codes[:filled], values[:filled], dofs, signals, dof_cols, sig_cols, parser.metadata
    )


def _whole_file(handle: BinaryIO, path: Path, skip: int, dofs: list[str], header: list[str]):
    """(codes, rows) by numpy's reader of the whole file, or None. Its number parser also
    takes 'nan' and 'inf' in any spelling, which the strict reader refuses (except the
    missing words in signal columns): the body may hold no 'n' beyond the step names'."""
    names = [NOMINAL, *dofs]
    table = {name: float(code) for code, name in enumerate(names, start=-1)}
    try:
        values = np.loadtxt(
            path,
            delimiter=",",
            skiprows=skip,
            comments=None,
            converters={0: table.__getitem__},
            encoding="utf-8",
            ndmin=2,
        )
    except (ValueError, KeyError, TypeError, UnicodeError):
        return None
    if values.shape[1] != len(header) or not len(values):
        return None
    codes = values[:, 0].astype(np.int8)
    expected = sum(
        name.lower().count("n") * int(np.count_nonzero(codes == code))
        for code, name in enumerate(names, start=-1)
    )
    found = 0
    for block in iter(lambda: handle.read(_BLOCK), b""):
        kept = block.translate(None, _NOT_N_OR_CR)  # one pass: only n, N and \r stay
        returns = kept.count(b"\r")
        # a carriage return must end a line (a block edge can split "\r\n": refused too)
        if returns and returns != block.count(b"\r\n"):
            return None
        found += len(kept) - returns
    return (codes, values) if found == expected else None


def _trace_of(codes, values, dofs, signals, dof_cols, sig_cols, metadata) -> Trace | None:
    """The trace of converted rows, or None if a value breaks a rule of the format."""
    filled = len(values)
    t = values[:, 1]
    r, s = values[:, dof_cols], values[:, sig_cols]
    if filled == 0 or (np.diff(t) < 0).any():
        return None
    if not np.isfinite(values).all() and (  # then only missing signal values are allowed
        not np.isfinite(t).all() or not np.isfinite(r).all() or np.isinf(s).any()
    ):
        return None
    changes = np.flatnonzero(np.diff(codes)) + 1
    starts, stops = np.r_[0, changes], np.r_[changes, filled]
    names = [NOMINAL, *dofs]
    steps = [
        Step(names[int(codes[a]) + 1], int(a), int(b)) for a, b in zip(starts, stops, strict=True)
    ]
    return Trace(dofs, signals, t, r, s, steps, metadata=metadata)


def _convert(data: bytes, names: list[bytes], fields: int):
    """Complete lines → (step codes: −1 nominal, i the i-th DOF; rows of numbers with 0 in
    the step column), or None if anything is unusual."""
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n")
        if b"\r" in data:
            return None
    while b"\n\n" in data:  # blank lines
        data = data.replace(b"\n\n", b"\n")
    data = data.strip(b"\n")
    if not data:
        return np.empty(0, np.int8), np.empty((0, fields))
    text = bytearray(data)
    chars = np.frombuffer(text, np.uint8)
    starts = np.r_[0, np.flatnonzero(chars == 10) + 1]
    codes = np.full(len(starts), -2, np.int8)
    last = len(chars) - 1
    for code, name in enumerate(names, start=-1):
        match = chars[np.minimum(starts + len(name), last)] == ord(",")
        for k, byte in enumerate(name):
            match &= chars[np.minimum(starts + k, last)] == byte
        codes[match] = code
        for k in range(len(name)):  # the step name becomes a 0 (its code is kept here)
            chars[starts[match] + k] = ord("0")
    if (codes == -2).any() or text.translate(None, _NUMBER_BYTES):
        return None
    body = text
    if b",," in body or b",\n" in body or body.endswith(b","):  # missing: empty fields
        body = body.replace(b",,", b",nan,").replace(b",,", b",nan,")
        body = body.replace(b",\n", b",nan\n") + (b"nan" if body.endswith(b",") else b"")
    try:
        numbers = np.loadtxt(
            body.decode("ascii").split("\n"),
            delimiter=",",
            comments=None,
            dtype=float,
            ndmin=2,
        )
    except ValueError:  # a field that is no number, a line with another field count
        return None
    if numbers.shape != (len(starts), fields):
        return None
    return codes, numbers


class _Parser:
    def __init__(self, source: str):
        self.source = source
        self.metadata: dict[str, str] = {}

    def error(self, problem: str, line: int, column: str | None = None) -> TraceFormatError:
        return TraceFormatError(problem, line=line, column=column, source=self.source)

    def parse(self, lines: list[str]) -> Trace:
        header: list[str] | None = None
        header_line = 0
        dof_cols: list[int] = []
        sig_cols: list[int] = []
        dofs: list[str] = []
        signals: list[str] = []
        names: list[str] = []
        t_values: list[float] = []
        r_rows: list[list[float]] = []
        s_rows: list[list[float]] = []
        steps: list[Step] = []
        last_t = -math.inf

        for number, raw in enumerate(lines, start=1):
            line = raw.rstrip("\r")
            stripped = line.strip()
            if not stripped:
                continue
            if stripped.startswith("#"):
                self.comment(stripped, number, header is None)
                continue
            fields = [f.strip() for f in line.split(",")]
            if header is None:
                header, header_line = fields, number
                dofs, signals, dof_cols, sig_cols = self.header(fields, number)
                continue
            if len(fields) != len(header):
                raise self.error(
                    f"{len(fields)} fields, the header (line {header_line}) has {len(header)}",
                    number,
                )
            step = fields[0]
            if step != NOMINAL and step not in dofs:
                raise self.error(
                    f"unknown step {step!r}: expected 'nominal' or one of the DOFs "
                    f"{', '.join(dofs)}",
                    number,
                    "1 (step)",
                )
            t = self.number(fields[1], number, 2, "t", missing_ok=False)
            if t < last_t:
                raise self.error(f"t goes backwards: {t!r} after {last_t!r}", number, "2 (t)")
            last_t = t
            r_rows.append(
                [self.number(fields[c], number, c + 1, header[c], False) for c in dof_cols]
            )
            s_rows.append(
                [self.number(fields[c], number, c + 1, header[c], True) for c in sig_cols]
            )
            t_values.append(t)
            row = len(t_values) - 1
            if steps and steps[-1].name == step:
                steps[-1] = Step(step, steps[-1].start, row + 1)
            else:
                steps.append(Step(step, row, row + 1))
            names.append(step)

        if header is None:
            last = max(1, len(lines) - (1 if lines and lines[-1] == "" else 0))
            raise self.error("no header line (step,t,r.<DOF>...,s.<signal>...)", last)
        if not t_values:
            raise self.error("no samples after the header", header_line)
        return Trace(
            dofs=dofs,
            signals=signals,
            t=np.array(t_values),
            r=np.array(r_rows, dtype=float).reshape(len(t_values), len(dofs)),
            s=np.array(s_rows, dtype=float).reshape(len(t_values), len(signals)),
            steps=steps,
            metadata=self.metadata,
        )

    def head(self, lines: list[str]):
        """The comment lines and the header (the last of ``lines``), as :meth:`parse`
        reads them: (header fields, dofs, signals, dof columns, signal columns)."""
        for number, line in enumerate(lines[:-1], start=1):
            stripped = line.rstrip("\r").strip()
            if stripped:
                self.comment(stripped, number, True)
        fields = [f.strip() for f in lines[-1].rstrip("\r").split(",")]
        return (fields, *self.header(fields, len(lines)))

    def comment(self, text: str, number: int, before_header: bool) -> None:
        version = _VERSION_LINE.match(text)
        if version and before_header:
            if version.group(1) != str(FORMAT_VERSION):
                raise self.error(
                    f"trace format version {version.group(1)!r} is not supported "
                    f"(this vsd reads version {FORMAT_VERSION})",
                    number,
                )
            return
        for word in text.lstrip("#").split():
            match = _METADATA_WORD.match(word)
            if match:
                self.metadata[match.group(1)] = match.group(2)

    def header(self, fields: list[str], number: int):
        if len(fields) < 2 or fields[0] != "step" or fields[1] != "t":
            raise self.error("the header must start with 'step,t'", number, "1")
        seen: set[str] = set()
        dofs, signals, dof_cols, sig_cols = [], [], [], []
        for index, name in enumerate(fields[2:], start=2):
            column = f"{index + 1} ({name})" if name else str(index + 1)
            if name in seen:
                raise self.error(f"column {name!r} appears twice", number, column)
            seen.add(name)
            prefix, _, rest = name.partition(".")
            if prefix not in ("r", "s") or not _:
                raise self.error(
                    f"column {name!r} has neither the 'r.' nor the 's.' prefix", number, column
                )
            if not _NAME.match(rest):
                raise self.error(
                    f"column {name!r} has no valid name after the prefix", number, column
                )
            if prefix == "r":
                dofs.append(rest)
                dof_cols.append(index)
            else:
                signals.append(rest)
                sig_cols.append(index)
        if not dofs:
            raise self.error("no robot columns (r.<DOF>)", number)
        if not signals:
            raise self.error("no signal columns (s.<signal>)", number)
        if NOMINAL in dofs:
            raise self.error("'nominal' cannot be a DOF name", number)
        return dofs, signals, dof_cols, sig_cols

    def number(self, text: str, line: int, col: int, name: str, missing_ok: bool) -> float:
        if text in MISSING_WORDS:
            if missing_ok:
                return math.nan
            raise self.error(
                "a value is required here (only signals may be missing)", line, f"{col} ({name})"
            )
        try:
            value = float(text)
        except ValueError:
            raise self.error(
                f"{_shorten(text)!r} is not a number", line, f"{col} ({name})"
            ) from None
        if not math.isfinite(value):
            raise self.error(f"{_shorten(text)!r} is not a finite number", line, f"{col} ({name})")
        return value


def _shorten(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[:limit] + "…"


# -- writing ------------------------------------------------------------------------------


def format_trace(trace: Trace, decimals: int | None = None) -> str:
    """The CSV text of a trace. Values are written exactly (shortest round-trip repr)
    unless ``decimals`` asks for fixed decimals (smaller files, for people)."""
    return "".join(_trace_lines(trace, decimals))


def _trace_lines(trace: Trace, decimals: int | None) -> Iterable[str]:
    fmt = _fmt if decimals is None else (lambda v: f"{v:.{decimals}f}")
    yield f"# vsd trace {FORMAT_VERSION}\n"
    if trace.metadata:
        words = " ".join(f"{k}={v}" for k, v in trace.metadata.items() if _metadata_safe(k, v))
        if words:
            yield f"# {words}\n"
    header = ["step", "t"] + [f"r.{d}" for d in trace.dofs] + [f"s.{s}" for s in trace.signals]
    yield ",".join(header) + "\n"
    for step in trace.steps:
        for i in range(step.start, step.stop):
            values = [fmt(trace.t[i])]
            values += [fmt(v) for v in trace.r[i]]
            values += ["" if math.isnan(v) else fmt(v) for v in trace.s[i]]
            yield step.name + "," + ",".join(values) + "\n"


def _metadata_safe(key: str, value: str) -> bool:
    return bool(_METADATA_WORD.match(f"{key}={value}")) and not any(c.isspace() for c in value)


def _fmt(value: float) -> str:
    return repr(float(value))


def write_trace(trace: Trace, path: str | os.PathLike, decimals: int | None = None) -> None:
    """Write a trace CSV atomically: a crash leaves either the old file or the new one."""
    atomic_write_text(Path(path), format_trace(trace, decimals))


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
