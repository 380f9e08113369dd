"""Reports: built for clean and for deliberately broken traces of the physics simulator;
the diagnostics find each injected irregularity (and none in a clean trace); images are
non-empty with the expected panels; the HTML is valid and self-contained."""

from __future__ import annotations

import itertools
from html.parser import HTMLParser

import pytest

from simulators.physics.example import example_cell, example_signals
from simulators.physics.play import JointPlay, typical_joint_map
from simulators.physics.robot import RobotConfig, SawTooth
from simulators.trace import SyntheticPlan, record_training
from vsd.report import figures
from vsd.report.build import build, write
from vsd.report.diagnostics import diagnose
from vsd.trace_csv import write_trace

HOME = (1200.0, -350.0, 900.0, 0.0, 0.0, 0.0)


def _trace(dofs=("X", "Y", "Z"), amplitude=2.0, speeds=(3.0,), robot=None, **cell):
    config = robot or RobotConfig(home=HOME, seed=1)
    c = example_cell(robot=config, seed=1, camera=False)
    for name, value in cell.items():
        sensor, attribute = name.split("__")
        setattr(c.sensor(sensor), attribute, value)
    plan = SyntheticPlan(dofs=dofs, amplitude={d: amplitude for d in dofs}, speeds=speeds)
    return record_training(c, example_signals(camera=False), plan)[0]


def _kinds(trace) -> dict:
    found = {}
    for f in diagnose(trace):
        found.setdefault(f.kind, set()).add((f.dof, f.signal))
    return found


def test_a_clean_trace_has_nothing_to_report():
    assert _kinds(_trace()) == {}


@pytest.mark.parametrize(
    "case, expected",
    [
        ("collision", {("saturation", "Z", "dz1")}),
        ("outliers", {("outliers", "X", "dx"), ("outliers", "Y", "dy")}),
        ("saw tooth", {("periodic", "X", "dy")}),
        ("play", {("hysteresis", "X", "dx"), ("hysteresis", "Z", "dz1")}),
        ("step", {("step", "X", "dz3")}),
        ("hole", {("hole", "Z", "dz1")}),
    ],
)
def test_each_injected_irregularity_is_found_where_it_is(case, expected):
    if case == "collision":
        trace = _trace(dz1__contact=63.6)
    elif case == "outliers":
        trace = _trace(**{f"{s}__outlier_rate": 0.01 for s in ("dx", "dy")})
    elif case == "saw tooth":
        trace = _trace(robot=RobotConfig(home=HOME, seed=1, saw_tooth=SawTooth(amplitude=0.05)))
    elif case == "play":
        play = JointPlay([0.03] * 6, typical_joint_map())
        trace = _trace(robot=RobotConfig(home=HOME, seed=1, play=play))
    elif case == "step":  # dz3 runs off the sheet onto the 20 mm plate at X +50
        trace = _trace(dofs=("X",), amplitude=60.0, speeds=(20.0,))
    else:  # the sensors leave their measuring range at Z ±25
        trace = _trace(dofs=("Z",), amplitude=27.0, speeds=(20.0,))
    found = {
        (kind, dof, signal) for kind, places in _kinds(trace).items() for dof, signal in places
    }
    assert expected <= found, found
    if case == "collision":  # nothing else than what was injected
        assert {k for k, _, _ in found} == {"saturation"}


class _Strict(HTMLParser):
    def __init__(self):
        super().__init__()
        self.stack, self.images, self.external = [], 0, []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images += 1
            if not attrs.get("src", "").startswith("data:image/png;base64,"):
                self.external.append(attrs.get("src"))
        elif tag in ("link", "script") or "href" in attrs:
            self.external.append(tag)
        if tag not in ("img", "meta", "br"):
            self.stack.append(tag)

    def handle_endtag(self, tag):
        assert self.stack and self.stack.pop() == tag, f"</{tag}> does not close its element"


def test_the_html_report_is_valid_and_self_contained(tmp_path):
    play = JointPlay([0.03] * 6, typical_joint_map())
    trace = _trace(robot=RobotConfig(home=HOME, seed=1, play=play), speeds=(2.0, 4.0))
    write_trace(trace, tmp_path / "t.csv")
    report = build(trace, "t.csv")
    headings = [s.heading for s in report.sections]
    assert headings[:2] == ["Trace diagnostics", "Nominal samples"]
    assert {"DOF step X", "Identification", "Residuals", "Hysteresis"} <= set(headings)
    step = dict(report.images)["step-X"]
    assert figures.count_axes(step) == len(trace.signals)  # one panel per signal
    (path,) = write(report, tmp_path / "out", "html")
    text = path.read_text()
    parser = _Strict()
    parser.feed(text)
    assert not parser.stack and not parser.external and parser.images == len(report.images)
    assert "hysteresis</b> in dx" in text and "Sample delay" in text


def test_png_and_pdf_reports_are_written(tmp_path):
    report = build(_trace(dofs=("X",)), "x.csv")
    pngs = write(report, tmp_path / "png", "png")
    assert all(p.stat().st_size > 1000 for p in pngs if p.suffix == ".png")
    (pdf,) = write(report, tmp_path / "pdf", "pdf")
    assert pdf.read_bytes().startswith(b"%PDF") and pdf.stat().st_size > 5000


def test_vsd_plot_writes_one_figure_and_refuses_a_dof_without_a_step(tmp_path, capsys):
    from vsd.cli.main import main

    write_trace(_trace(dofs=("X", "Y")), tmp_path / "t.csv")
    out = tmp_path / "y.png"
    assert main(["plot", str(tmp_path / "t.csv"), "step", "--dof", "Y", "--out", str(out)]) == 0
    assert out.read_bytes().startswith(b"\x89PNG")
    assert main(["plot", str(tmp_path / "t.csv"), "step", "--dof", "Z"]) == 2
    assert "--dof must be one of X, Y" in capsys.readouterr().err


# -- the PDF carries the HTML's content; figures with units and readable ticks ------------


def _texts_of(fig) -> str:
    return "\n".join(t.get_text() for t in fig.texts)


def test_the_pdf_has_a_title_page_and_the_same_text_as_the_html(tmp_path):
    from vsd.report.document import Items, Text
    from vsd.report.pdf import pages

    play = JointPlay([0.03] * 6, typical_joint_map())
    trace = _trace(robot=RobotConfig(home=HOME, seed=1, play=play), dofs=("X", "Z"))
    report = build(trace, "t.csv")
    saved = []
    pages(report, saved.append)
    title = _texts_of(saved[0])
    for key, value in report.facts:
        assert key in title and value in title
    everything = " ".join(" ".join(_texts_of(f).split()) for f in saved)
    expected = []
    for section in report.sections:
        for block in section.blocks:
            if isinstance(block, Text):
                expected.append(block.text)
            elif isinstance(block, Items):
                expected += [f"{i.strong} {i.text}" for i in block.items]
            else:
                expected += [cell for row in block.rows for cell in row if cell]
    compact = everything.replace(" ", "")
    missing = [text for text in expected if text.replace(" ", "") not in compact]
    assert not missing, missing
    assert any("hysteresis" in text for text in expected)  # the findings are in it
    figures_in_pdf = [f for f in saved if f in {fig for _, fig in report.images}]
    assert len(figures_in_pdf) == len(report.images)
    (pdf,) = write(report, tmp_path, "pdf")
    assert pdf.read_bytes().startswith(b"%PDF")


def _draw(fig):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig).draw()
    return fig.canvas.get_renderer()


def _tick_labels_overlap(fig) -> list:
    renderer = _draw(fig)
    clashes = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        for axis in (ax.xaxis, ax.yaxis):
            boxes = [
                label.get_window_extent(renderer)
                for label in axis.get_ticklabels()
                if label.get_visible() and label.get_text()
            ]
            for a, b in itertools.pairwise(boxes):
                if a.overlaps(b):
                    clashes.append((ax.get_title(), axis.axis_name))
    return clashes


def test_figures_have_units_plain_ticks_that_do_not_overlap_and_matching_colours():
    trace = _trace(dofs=("X", "A"), speeds=(3.0,))
    trace.metadata.update({f"unit.{s}": "mm" for s in trace.signals})
    report = build(trace, "t.csv")
    images = dict(report.images)
    for name, fig in images.items():
        assert not _tick_labels_overlap(fig), name
        _draw(fig)
        for ax in fig.axes:
            for axis in (ax.xaxis, ax.yaxis):
                assert axis.get_major_formatter().get_offset() == "", (name, ax.get_title())
    step = images["step-X"].axes[0]
    assert step.get_xlabel() == "ΔX (mm)" and step.get_ylabel() == "value (mm)"
    assert images["step-A"].axes[0].get_xlabel() == "ΔA (°)"
    nominal = images["nominal"].axes[0]
    assert nominal.get_xlabel() == "deviation (mm)" and nominal.get_ylabel() == "samples"
    residual = images["residuals"].axes[0]
    assert residual.get_xlabel() == "t (s)" and "(mm)" in residual.get_ylabel()
    for ax in images["lambda"].axes:
        ticks = ax.get_yticks()
        if ax.get_ylabel() == "non-zero weights":
            assert all(float(t).is_integer() for t in ticks), ticks
    hysteresis = images["hysteresis"].axes[0]
    assert hysteresis.get_xlabel() == "speed (mm/s)" and hysteresis.get_ylabel() == "h (mm)"
    markers = {line.get_label(): line.get_color() for line in hysteresis.get_lines()}
    legend = {
        t.get_text(): h.get_color()
        for t, h in zip(
            hysteresis.get_legend().get_texts(), hysteresis.get_legend().legend_handles, strict=True
        )
    }
    assert legend and all(markers[name] == colour for name, colour in legend.items())


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o077, 0o600)])
def test_report_files_get_the_umasks_mode(tmp_path, umask, mode):
    import os

    report = build(_trace(dofs=("X",)), "x.csv")
    old = os.umask(umask)
    try:
        paths = write(report, tmp_path / "html", "html") + write(report, tmp_path / "png", "png")
    finally:
        os.umask(old)
    assert {p.stat().st_mode & 0o777 for p in paths} == {mode}
    assert not list(tmp_path.rglob(".*.tmp"))


def _saved(store, trace, J, **kw) -> int:
    """A model of the trace's X and Y with ``J`` saved in ``store``: its version."""
    import numpy as np

    return store.save(
        dofs=["X", "Y"],
        signals=list(trace.signals),
        J=J,
        F=np.zeros((2, len(trace.signals))),
        s0=trace.s0,
        r0=trace.r0[:2],
        noise=np.ones(len(trace.signals)),
        quality={"method": "weighted", "cod": [0.99, 0.98], "cod_total": 0.97, "condition": 1.5},
        trace="t.csv",
        config_hash="x",
        **kw,
    )


def test_a_stored_models_j_is_shown_with_the_quality_it_was_stored_with(tmp_path):
    import numpy as np

    from vsd.model_store import ModelStore

    trace = _trace(dofs=("X", "Y"))
    J = np.arange(len(trace.signals) * 2, dtype=float).reshape(-1, 2) / 10
    store = ModelStore(tmp_path / "models")
    version = _saved(store, trace, J)
    path = tmp_path / "models" / f"model-{version:06d}.json"
    report = build(trace, "t.csv", path)
    identification = next(s for s in report.sections if s.heading == "Identification")
    assert any(
        f"model version {version} (weighted)" in b.text
        for b in identification.blocks
        if hasattr(b, "text")
    )
    ((_, table),) = [(k, b) for k, b in enumerate(identification.blocks) if hasattr(b, "rows")]
    assert table.rows[1] == (trace.signals[1], "0.2", "0.3")
    assert ("model", f"{path} (version {version}, weighted)") in report.facts


def _on_a_terminal(args: list[str], cwd) -> tuple[int, str, str]:
    """Run with stderr on a pseudo-terminal (as a person runs it); stdout a pipe."""
    import os
    import pty
    import subprocess
    import sys

    master, slave = pty.openpty()
    process = subprocess.Popen(
        [sys.executable, *args], stdout=subprocess.PIPE, stderr=slave, cwd=cwd
    )
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed its end
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    out = process.stdout.read().decode()
    process.stdout.close()
    return process.wait(), out, b"".join(chunks).decode(errors="replace")


def test_vsd_report_shows_its_stages_on_a_terminal_only(tmp_path):
    import subprocess
    import sys

    trace = tmp_path / "t.csv"
    write_trace(_trace(dofs=("X",)), trace)
    args = ["-m", "vsd.cli.main", "report", str(trace), "--out", str(tmp_path / "r")]
    code, out, err = _on_a_terminal(args, tmp_path)
    assert code == 0 and out.strip() == str(tmp_path / "r" / "report.html"), (out, err)
    stages = [line for line in err.splitlines() if line.startswith("vsd report: ")]
    assert len(stages) >= 4 and any("identification" in s for s in stages), err
    piped = subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=tmp_path)
    assert piped.returncode == 0 and piped.stderr == ""


def test_a_model_record_with_malformed_ranges_keeps_the_well_formed_ones():
    from types import SimpleNamespace

    import numpy as np

    from vsd.report.build import _ModelView

    quality = {"cod": [1.0, 1.0], "linear_range": {"X": [-1.0, 1.0], "Y": [-(10**400), 1.0]}}
    model = SimpleNamespace(
        version=3, dofs=["X", "Y"], signals=["a", "b"], J=np.eye(2), quality=quality
    )
    assert _ModelView.of(model).linear_range == {"X": (-1.0, 1.0)}  # Y: from the trace


def test_a_stored_models_joint_play_is_said_in_the_identification(tmp_path):
    import numpy as np

    from vsd.control.joint_play import JointPlayModel
    from vsd.model_store import ModelStore

    trace = _trace(dofs=("X", "Y"))
    play = JointPlayModel(("X", "Y"), ("A1", "A2"), np.diag([0.057, 0.046]), [0.0029, 0.0031])
    store = ModelStore(tmp_path / "models")
    J = np.ones((len(trace.signals), 2))
    with_play = _saved(store, trace, J, joint_play=play.record())
    without = _saved(store, trace, J)

    def texts(version: int) -> str:
        report = build(trace, "t.csv", tmp_path / "models" / f"model-{version:06d}.json")
        section = next(s for s in report.sections if s.heading == "Identification")
        return " ".join(b.text for b in section.blocks if hasattr(b, "text"))

    assert "joint play A1 ±0.0029°, A2 ±0.0031° (X, Y)" in texts(with_play)
    assert "no joint play model" in texts(without)
