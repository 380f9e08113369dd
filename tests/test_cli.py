"""``vsd identify`` and ``vsd compare`` as the contract (docs/cli-json.md) says."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import three_dof_cell
from vsd.cli.main import main
from vsd.trace_csv import write_trace

CONTRACT_FIELDS = {
    "method",
    "dofs",
    "signals",
    "jacobian",
    "feature_jacobian",
    "rss",
    "cod",
    "cod_total",
    "condition",
    "lambda",
    "nonzero",
    "s0",
    "r0",
    "noise",
    "samples",
    "linear_range",
}


@pytest.fixture
def trace_file(tmp_path, rng):
    cell = three_dof_cell(hysteresis=0.005 * np.ones((3, 4)))
    trace = cell.trace([2.0, 2.0, 2.0], speed=2.0, rng=rng, metadata={"cell": "test"})
    path = tmp_path / "trace.csv"
    write_trace(trace, path)
    return path


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_identify_json_has_the_contract_fields_and_shapes(capsys, trace_file):
    code, out, err = run(capsys, "identify", trace_file, "--json")
    assert code == 0 and err == ""
    doc = json.loads(out)
    assert doc.keys() >= CONTRACT_FIELDS
    assert doc["method"] == "lasso"  # the default method
    assert doc["dofs"] == ["X", "Y", "Z"] and doc["signals"] == ["d1", "d2", "d3", "d4"]
    assert np.shape(doc["jacobian"]) == (4, 3)  # n rows of m
    assert np.shape(doc["feature_jacobian"]) == (3, 4)  # m rows of n
    for key in ("rss", "cod", "lambda", "nonzero", "r0"):
        assert len(doc[key]) == 3, key
    for key in ("s0", "noise"):
        assert len(doc[key]) == 4, key
    assert set(doc["linear_range"]) == {"X", "Y", "Z"}
    np.testing.assert_allclose(
        np.array(doc["cod"]) / 1.0,
        0.95
        * np.array(
            json.loads(run(capsys, "identify", trace_file, "--json", "--method", "direct")[1])[
                "cod"
            ]
        ),
        rtol=1e-9,
    )
    np.testing.assert_allclose(doc["s0"], [10.0, 12.0, 8.0, 10.5], atol=0.01)


@pytest.mark.parametrize(
    ("args", "check"),
    [
        (["--method", "feature"], lambda d: d["lambda"] is None),
        (["--method", "weighted"], lambda d: d["weights"] is not None),
        (["--method", "direct"], lambda d: d["condition"] > 1),
        (["--method", "ridge", "--lambda", "10"], lambda d: d["lambda"] == [10.0] * 3),
        (["--method", "lasso", "--lambda", "1,2,3"], lambda d: d["lambda"] == [1.0, 2.0, 3.0]),
        (["--method", "lasso", "--cod-drop", "0.1"], lambda d: d["cod_drop"] == 0.1),
        (["--disable-signal", "d4"], lambda d: d["jacobian"][3] == [0.0, 0.0, 0.0]),
        (["--method", "direct", "--disable", "d1:Y"], lambda d: d["jacobian"][0][1] == 0.0),
        (
            ["--disable-dof", "Z"],
            lambda d: d["condition"] is None and [row[2] for row in d["jacobian"]] == [0.0] * 4,
        ),
        (["--exclude-dof", "Z"], lambda d: d["dofs"] == ["X", "Y"]),
        (
            ["--method", "weighted", "--weights", "d1=1,d2=1,d3=1,d4=inf"],
            lambda d: d["jacobian"][3] == [0.0, 0.0, 0.0],
        ),
        (["--no-range-check"], lambda d: d["samples"] > 0),
    ],
)
def test_identify_options(capsys, trace_file, args, check):
    code, out, err = run(capsys, "identify", trace_file, "--json", *args)
    assert code == 0, err
    assert check(json.loads(out))


def test_identify_prints_tables_for_people(capsys, trace_file):
    code, out, _ = run(capsys, "identify", trace_file, "--method", "weighted")
    assert code == 0
    for words in (
        "Nominal statistics",
        "Linear range per DOF",
        "Jacobian J",
        "Quality per DOF",
        "COD total",
        "κ(J)",
    ):
        assert words in out
    assert "d1" in out and " X " in out


@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["--method", "feature", "--disable", "d1:Y"], 1, "cannot be split per DOF"),
        (["--disable-signal", "nope"], 1, "unknown signal 'nope'"),
        (["--method", "feature", "--lambda", "1"], 2, "--lambda and --cod-drop go with"),
        (["--lambda", "1", "--cod-drop", "0.1"], 2, "not both"),
        (["--lambda", "x"], 2, "'x' is not a number"),
        (["--lambda", "1,2"], 2, "one value or 3"),
        (["--weights", "1,2,3,4"], 2, "--weights goes with --method weighted"),
        (["--method", "weighted", "--weights", "1,2"], 2, "2 values for 4 signals"),
        (["--disable", "d1"], 2, "expected SIGNAL:DOF"),
        (["--cod-drop", "1.5"], 2, "must be in [0, 1)"),
    ],
)
def test_bad_options_give_one_line_and_a_non_zero_exit(capsys, trace_file, args, code, words):
    got, out, err = run(capsys, "identify", trace_file, *args)
    assert got == code
    assert out == ""
    assert words in err and err.count("\n") == 1


def test_a_malformed_trace_names_line_and_column(capsys, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("step,t,r.X,s.a\nX,0,1,1\nX,0.1,1,oops\n")
    code, out, err = run(capsys, "identify", bad)
    assert code == 1 and out == ""
    assert err.strip() == f"vsd identify: error: {bad}:3: column 4 (s.a): 'oops' is not a number"


def test_a_missing_file_is_a_one_line_error(capsys, tmp_path):
    code, _, err = run(capsys, "identify", tmp_path / "none.csv")
    assert code == 1 and "No such file" in err and err.count("\n") == 1


def test_compare_lists_every_method(capsys, trace_file):
    code, out, _ = run(capsys, "compare", trace_file, "--json")
    assert code == 0
    doc = json.loads(out)
    methods = {entry["method"]: entry for entry in doc["methods"]}
    assert set(methods) == {"feature", "weighted", "direct", "ridge", "lasso"}
    for entry in methods.values():
        assert {
            "cod",
            "cod_total",
            "condition",
            "nonzero",
            "reconstruction_noise",
            "form_sensitivity",
        } <= entry.keys()
    assert sum(methods["lasso"]["nonzero"]) < sum(methods["direct"]["nonzero"])
    code, text, _ = run(capsys, "compare", trace_file)
    assert "COD per DOF" in text and "Form-deviation sensitivity" in text


def test_compare_explains_a_method_it_cannot_run(capsys, tmp_path):
    path = tmp_path / "one-nominal-sample.csv"  # no σ from a single nominal sample
    path.write_text(
        "step,t,r.X,s.a,s.b\nnominal,-1,0,0,0\n"
        + "".join(f"X,{i},{x},{x * 0.5},{-x}\n" for i, x in enumerate(np.linspace(-1, 1, 30)))
    )
    code, out, _ = run(capsys, "compare", path, "--json")
    assert code == 0
    weighted = next(e for e in json.loads(out)["methods"] if e["method"] == "weighted")
    assert "no noise estimate" in weighted["error"]


def test_the_installed_console_script_runs_the_bundled_example():
    done = subprocess.run(
        [sys.executable, "-m", "vsd.cli.main", "identify", "--example", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert doc["dofs"] == ["X", "Y", "Z", "A"]
    # the bundled trace saturates gap1 above X ≈ 4 mm and loses hole_y below Y ≈ −4.2 mm
    assert 3.8 < doc["linear_range"]["X"][1] < 4.2
    assert -4.3 < doc["linear_range"]["Y"][0] < -4.0


# -- issue 21: identify/compare on bad input, pipes, usage errors (H2) --------------------


def _no_nominal(tmp_path):
    path = tmp_path / "no-nominal.csv"
    path.write_text(
        "step,t,r.X,s.a,s.b\n"
        + "".join(f"X,{i},{x},{x * 0.5},{-x}\n" for i, x in enumerate(np.linspace(-1, 1, 30)))
    )
    return path


@pytest.mark.parametrize("command", ["identify", "compare"])
def test_a_trace_without_nominal_rows_is_refused_in_one_line(capsys, tmp_path, command):
    code, out, err = run(capsys, command, _no_nominal(tmp_path))
    assert code == 1 and out == ""
    assert "no nominal step" in err and err.count("\n") == 1


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--lambda", "-5"], "finite and ≥ 0"),
        (["--lambda", "nan"], "'nan' is not a finite number"),
        (["--cod-drop", "1.5"], "--cod-drop must be in [0, 1)"),
        (["--cod-drop", "-0.1"], "--cod-drop must be in [0, 1)"),
        (["--method", "weighted", "--weights", "abc"], "--weights: 'abc' is not a number"),
        (["--method", "weighted", "--weights", "1,2"], "2 values for 4 signals (d1, d2, d3, d4)"),
    ],
)
def test_malformed_option_values_are_usage_errors(capsys, trace_file, args, words):
    code, out, err = run(capsys, "identify", trace_file, *args)
    assert (code, out) == (2, "")
    assert err == f"vsd identify: usage error: {err.split('usage error: ', 1)[1]}"
    assert words in err and err.count("\n") == 1


def test_compare_cod_drop_out_of_range_is_a_usage_error(capsys, trace_file):
    code, _, err = run(capsys, "compare", trace_file, "--cod-drop", "1.5")
    assert code == 2 and "--cod-drop must be in [0, 1)" in err


def test_method_help_shows_the_default(capsys):
    with pytest.raises(SystemExit):
        main(["identify", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "solution method (default: lasso)" in text


def test_compare_into_a_closed_pipe_ends_quietly(trace_file):
    script = (
        "import sys; from vsd.cli.main import main; "
        f"sys.exit(main(['compare', {str(trace_file)!r}]))"
    )
    done = subprocess.run(
        f"{sys.executable} -c {script!r} | head -n 1",
        shell=True,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.stdout.startswith("vsd compare")
    assert "Broken pipe" not in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_an_output_path_that_is_a_file_is_one_clear_line(capsys, tmp_path):
    blocker = tmp_path / "taken"
    blocker.write_text("a file, not a folder")
    from vsd.example_cell import bundled_example_path

    code, _, err = run(capsys, "report", bundled_example_path(), "--out", blocker)
    assert code == 1 and err.count("\n") == 1
    assert str(blocker) in err and "File exists" not in err


def test_help_lists_every_command_with_its_modules_line():
    from vsd.cli.main import COMMANDS, build_parser

    full = build_parser()._subparsers._group_actions[0]._choices_actions
    assert {a.dest: a.help for a in full} == {name: line for name, (_, line) in COMMANDS.items()}


def test_help_imports_neither_numpy_nor_scipy_nor_pydantic():
    code = (
        "import sys; from vsd.cli.main import main\n"
        "try: main(['--help'])\nexcept SystemExit: pass\n"
        "print(sorted(m for m in ('numpy', 'scipy', 'pydantic', 'sklearn') if m in sys.modules))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_help_imports_only_argparse_and_the_cli_itself():
    """``vsd --help`` loads what argparse needs to print a help and vsd.cli's own modules,
    nothing more: any other import is start-up time (issue 23: ≤ 0.15 s). ``typing`` and
    ``shutil`` (with bz2 and lzma, for argparse's terminal width) were a third of the time
    above the interpreter's own start."""
    modules = "print(' '.join(sorted(sys.modules)))"
    floor = f"import sys, argparse, gettext, locale, textwrap; {modules}"
    help_ = (
        "import sys; from vsd.cli.main import main\n"
        f"try: main(['--help'])\nexcept SystemExit: pass\n{modules}"
    )

    def loaded(code: str) -> set[str]:
        done = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
        )
        return set(done.stdout.strip().splitlines()[-1].split())

    extra = loaded(help_) - loaded(floor)
    assert extra <= {"vsd", "vsd.cli", "vsd.cli.main"}, sorted(extra)
