"""The trace CSV contract: reading, writing, and an error naming line and column for every
kind of malformed file."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vsd.trace import NOMINAL, Trace
from vsd.trace_csv import TraceFormatError, format_trace, parse_trace, read_trace, write_trace

CONTRACT_EXAMPLE = """\
# vsd trace 1
# cell=door-left-3 recorded=2026-12-12T09:14:03Z robot=KR60HA
step,t,r.X,r.Y,r.Z,r.A,s.gap1,s.gap2,s.edge_x,s.hole_y
nominal,0.000,1200.000,-350.000,900.000,0.000,1.013,0.998,12.402,-3.101
nominal,0.012,1200.001,-349.999,900.000,0.000,1.011,0.999,12.398,-3.099
X,0.450,1200.004,-350.000,900.000,0.000,1.014,0.997,12.391,-3.100
X,0.462,1200.016,-350.000,900.000,0.000,1.026,,12.391,nan
"""


def test_contract_example_is_read_with_working_point_and_metadata():
    trace = parse_trace(CONTRACT_EXAMPLE)
    assert trace.dofs == ["X", "Y", "Z", "A"]
    assert trace.signals == ["gap1", "gap2", "edge_x", "hole_y"]
    assert trace.metadata == {
        "cell": "door-left-3",
        "recorded": "2026-12-12T09:14:03Z",
        "robot": "KR60HA",
    }
    assert [s.name for s in trace.steps] == [NOMINAL, "X"]
    np.testing.assert_allclose(trace.s0, [1.012, 0.9985, 12.400, -3.100])
    np.testing.assert_allclose(trace.r0, [1200.0005, -349.9995, 900.0, 0.0])
    dR, dS = trace.deviations()
    np.testing.assert_allclose(dR[:, 0], [0.0035, 0.0155])
    assert math.isnan(dS[1, 1]) and math.isnan(dS[1, 3])  # empty and 'nan' are missing
    np.testing.assert_allclose(trace.noise[0], np.std([1.013, 1.011], ddof=1))


def test_without_nominal_step_values_are_deviations_and_noise_is_unknown():
    trace = parse_trace("step,t,r.X,s.a\nX,0,1.5,2.5\nX,0.1,2.0,3.0\n")
    assert not trace.has_nominal
    np.testing.assert_array_equal(trace.s0, [0.0])
    np.testing.assert_array_equal(trace.r0, [0.0])
    assert math.isnan(trace.noise[0])


def test_several_steps_of_one_dof_stay_separate():
    text = "step,t,r.X,s.a\nX,0,1,1\nX,1,2,2\nnominal,2,0,0\nX,3,1,1\n"
    trace = parse_trace(text)
    assert [(s.name, s.start, s.stop) for s in trace.steps] == [
        ("X", 0, 2),
        (NOMINAL, 2, 3),
        ("X", 3, 4),
    ]


@pytest.mark.parametrize(
    ("text", "line", "column", "words"),
    [
        ("step,t,r.X,s.a\nY,0,1,1\n", 2, "1 (step)", "unknown step 'Y'"),
        ("step,t,r.X,s.a\nX,0,1\n", 2, None, "3 fields"),
        ("step,t,r.X,s.a\nX,0,1,1,5\n", 2, None, "5 fields"),
        ("step,t,r.X,s.a\nX,0,1,abc\n", 2, "4 (s.a)", "'abc' is not a number"),
        ("step,t,r.X,s.a\nX,0,one,1\n", 2, "3 (r.X)", "not a number"),
        ("step,t,r.X,s.a\nX,zero,1,1\n", 2, "2 (t)", "not a number"),
        ("step,t,r.X,s.a\nX,0,,1\n", 2, "3 (r.X)", "required"),
        ("step,t,r.X,s.a\nX,,1,1\n", 2, "2 (t)", "required"),
        ("step,t,r.X,s.a\nX,0,1,inf\n", 2, "4 (s.a)", "finite"),
        ("step,t,r.X,gap\nX,0,1,1\n", 1, "4 (gap)", "neither"),
        ("step,t,r.X,s.a,s.a\nX,0,1,1,1\n", 1, "5 (s.a)", "twice"),
        ("step,t,r.X,s.\nX,0,1,1\n", 1, "4 (s.)", "no valid name"),
        ("t,step,r.X,s.a\n0,X,1,1\n", 1, "1", "start with 'step,t'"),
        ("step,t,s.a\nnominal,0,1\n", 1, None, "no robot columns"),
        ("step,t,r.X\nnominal,0,1\n", 1, None, "no signal columns"),
        ("step,t,r.X,s.a\nX,1,1,1\nX,0.5,1,1\n", 3, "2 (t)", "backwards"),
        ("# vsd trace 2\nstep,t,r.X,s.a\nX,0,1,1\n", 1, None, "version '2'"),
        ("# only a comment\n", 1, None, "no header"),
        ("step,t,r.X,s.a\n", 1, None, "no samples"),
    ],
)
def test_malformed_files_name_line_and_column(text, line, column, words):
    with pytest.raises(TraceFormatError) as info:
        parse_trace(text, source="bad.csv")
    error = info.value
    assert error.line == line
    assert error.column == column
    assert words in error.problem
    assert str(error).startswith(f"bad.csv:{line}")


def test_line_numbers_count_comments_and_blank_lines():
    text = "# c\n\nstep,t,r.X,s.a\n# c\nX,0,1,1\n\nX,0,1,zz\n"
    with pytest.raises(TraceFormatError) as info:
        parse_trace(text)
    assert info.value.line == 7


def test_windows_line_endings_and_spaces_are_accepted():
    trace = parse_trace("step, t, r.X, s.a\r\nX, 0, 1, 2\r\n")
    assert trace.signals == ["a"] and trace.s[0, 0] == 2.0


def test_read_trace_reports_file_name_and_binary_junk(tmp_path):
    path = tmp_path / "junk.csv"
    path.write_bytes(b"step,t,r.X,s.a\n\xff\xfe\x00\n")
    with pytest.raises(TraceFormatError) as info:
        read_trace(path)
    assert str(path) in str(info.value) and "UTF-8" in str(info.value)


# -- writing ------------------------------------------------------------------------------

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@st.composite
def traces(draw):
    m = draw(st.integers(1, 3))
    n = draw(st.integers(1, 4))
    dofs = ["X", "Y", "Z"][:m]
    signals = [f"s{j}" for j in range(n)]
    blocks = []
    t = 0.0
    for name in draw(st.lists(st.sampled_from([NOMINAL, *dofs]), min_size=1, max_size=4)):
        k = draw(st.integers(1, 5))
        ts = t + np.cumsum(draw(st.lists(st.floats(0, 10), min_size=k, max_size=k)))
        t = float(ts[-1])
        r = np.array(draw(st.lists(finite, min_size=k * m, max_size=k * m))).reshape(k, m)
        s_vals = draw(
            st.lists(st.one_of(finite, st.just(math.nan)), min_size=k * n, max_size=k * n)
        )
        blocks.append((name, ts, r, np.array(s_vals).reshape(k, n)))
    return Trace.from_blocks(dofs, signals, blocks, metadata={"cell": "c1"})


@given(traces())
@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
def test_write_then_read_gives_the_same_trace_exactly(trace):
    back = parse_trace(format_trace(trace))
    assert back.dofs == trace.dofs and back.signals == trace.signals
    np.testing.assert_array_equal(back.t, trace.t)
    np.testing.assert_array_equal(back.r, trace.r)
    np.testing.assert_array_equal(back.s, trace.s)  # NaN positions equal too
    merged = [s.name for s in trace.steps]
    assert [s.name for s in back.steps] == [
        name for i, name in enumerate(merged) if i == 0 or merged[i - 1] != name
    ]
    assert back.metadata == {"cell": "c1"}


def test_write_is_atomic_and_replaces(tmp_path):
    trace = parse_trace(CONTRACT_EXAMPLE)
    path = tmp_path / "sub" / "trace.csv"
    path.parent.mkdir()
    path.write_text("old")
    write_trace(trace, path)
    assert read_trace(path).signals == trace.signals
    assert os.listdir(path.parent) == ["trace.csv"]  # no temp file left behind


# -- property tests of the reader ---------------------------------------------------------


@given(st.text(max_size=400))
@settings(max_examples=300)
def test_arbitrary_text_raises_only_trace_format_error(text):
    try:
        trace = parse_trace(text)
    except TraceFormatError:
        return
    assert len(trace) > 0


field_text = st.one_of(
    st.sampled_from(["", "nan", "1e309", "-0", "0x10", "1,5", " ", "X", "nominal", "#"]),
    st.text(max_size=6),
    finite.map(repr),
)


@given(st.integers(0, 200), field_text)
@settings(max_examples=300)
def test_a_corrupted_field_is_rejected_or_read_never_crashes(position, junk):
    lines = CONTRACT_EXAMPLE.splitlines()
    row = 3 + position % 4
    fields = lines[row].split(",")
    fields[position % len(fields)] = junk
    lines[row] = ",".join(fields)
    try:
        trace = parse_trace("\n".join(lines))
    except TraceFormatError as exc:
        assert exc.line >= 1
        return
    assert trace.s.shape[1] == 4 and len(trace) >= 3  # a leading "#" makes a comment


# -- the fast path and its fallback (issue 23), BOM (issue 21) --------------------------


def _big_text(rows: int = 5000) -> str:
    lines = ["# vsd trace 1", "# cell=big", "step,t,r.X,r.Y,s.a,s.b"]
    lines += [f"nominal,{i * 0.004!r},1.0,2.0,{i % 7 * 0.1!r}," for i in range(100)]
    for k, name in enumerate(("X", "Y")):
        start = 100 + k * rows
        lines += [
            f"{name},{(start + i) * 0.004!r},{i * 1e-3!r},-2.5e-3,1.5,{i!r}" for i in range(rows)
        ]
    return "\n".join(lines) + "\n"


def test_the_fast_reader_gives_what_the_strict_reader_gives(tmp_path):
    from vsd.trace_csv import _Parser, _read_fast

    text = _big_text()
    path = tmp_path / "big.csv"
    path.write_text(text)
    with path.open("rb") as handle:
        fast = _read_fast(handle, str(path))
    assert fast is not None  # a well-formed file takes the fast path
    strict = _Parser(str(path)).parse(text.split("\n"))
    assert fast.steps == strict.steps and fast.metadata == strict.metadata == {"cell": "big"}
    for name in ("t", "r", "s"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(strict, name))
    assert np.isnan(fast.s[:100, 1]).all()  # empty fields are missing values


def test_a_file_without_missing_values_is_read_whole_as_the_strict_reader_reads_it(tmp_path):
    from vsd.trace_csv import _Parser, _whole_file

    text = _big_text().replace(",\n", ",7.5\n")  # no empty field left
    path = tmp_path / "whole.csv"
    path.write_text(text)
    with path.open("rb") as handle:
        for _ in range(3):  # the two comment lines and the header
            handle.readline()
        assert _whole_file(handle, path, 3, ["X", "Y"], text.split("\n")[2].split(",")) is not None
    fast, strict = read_trace(path), _Parser(str(path)).parse(text.split("\n"))
    assert fast.steps == strict.steps and fast.metadata == strict.metadata
    for name in ("t", "r", "s"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(strict, name))


@pytest.mark.parametrize(
    ("bad", "column", "words"),
    [
        ("X,T,1,2,3,4,5", None, "7 fields"),
        ("X,T,1,2,1e999,4", "5 (s.a)", "not a finite number"),
        ("X,T,1,2,nAn,4", "5 (s.a)", "not a finite number"),
        ("X,T,1,,3,4", "4 (r.Y)", "required"),
        ("Q,T,1,2,3,4", "1 (step)", "unknown step 'Q'"),
        ("5,T,1,2,3,4", "1 (step)", "unknown step '5'"),
        ("X,T,1,2,3,4 # note", "6 (s.b)", "not a number"),
        ("X,0.0,1,2,3,4", "2 (t)", "backwards"),
    ],
)
def test_an_error_deep_in_a_big_file_is_found_with_line_and_column(tmp_path, bad, column, words):
    lines = _big_text().split("\n")
    where = 7000
    lines[where - 1] = bad.replace("T", lines[where - 1].split(",")[1])
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines))
    with pytest.raises(TraceFormatError) as info:
        read_trace(path)
    assert (info.value.line, info.value.column) == (where, column)
    assert words in info.value.problem and str(info.value).startswith(f"{path}:{where}")


def test_a_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_bytes(b"\xef\xbb\xbfstep,t,r.X,s.a\r\nX,0,1,2\r\nX,1,2,3\r\n")
    trace = read_trace(path)
    assert trace.dofs == ["X"] and trace.signals == ["a"] and len(trace) == 2
    assert parse_trace("\ufeffstep,t,r.X,s.a\nX,0,1,2\n").signals == ["a"]
