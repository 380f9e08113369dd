"""Every fuzz target over its saved corpus (the reproducers of issue 17 among them) and
the inputs made at run time, then a few seconds of coverage-guided fuzzing from there
(``FUZZ_CI_SECONDS``, default 1): a regression in any parser fails here. ``make fuzz``
runs them for longer."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fuzz.seeds import generated
from tests.fuzz.targets import CORPUS, TARGETS, load

REPO = Path(__file__).resolve().parents[2]
SECONDS = int(os.environ.get("FUZZ_CI_SECONDS", "1"))

# Targets whose parser is still being fixed: the replay must fail until it is (strict), so
# CI shows the day it passes and the mark must go.
UNFIXED: dict[str, str] = {}


def _params():
    for name in TARGETS:
        marks = [pytest.mark.xfail(strict=True, reason=UNFIXED[name])] if name in UNFIXED else []
        yield pytest.param(name, marks=marks, id=name)


def _inputs(name: str, extra: Path) -> list[Path]:
    extra.mkdir()
    for file, data in generated(name).items():
        (extra / file).write_bytes(data)
    saved = sorted((CORPUS / name).iterdir()) if (CORPUS / name).is_dir() else []
    return saved + sorted(extra.iterdir())


@pytest.mark.timeout(240)
@pytest.mark.parametrize("name", list(_params()))
def test_fuzz_target_over_its_corpus_and_a_few_seconds_more(name, tmp_path):
    target = load(name)
    inputs = _inputs(name, tmp_path / "generated")
    assert inputs, f"no corpus for {name}"
    for path in inputs:
        try:
            target(path.read_bytes())
        except Exception as exc:
            raise AssertionError(f"{name}: corpus input {path.name}: {exc!r}") from exc
    found = tmp_path / "found"
    found.mkdir()
    run = subprocess.run(
        [
            sys.executable, "-m", "tests.fuzz.run", name, str(found), str(CORPUS / name),
            str(tmp_path / "generated"), f"-max_total_time={SECONDS}", "-seed=1",
            "-timeout=30", "-rss_limit_mb=2048", "-max_len=65536",
            f"-artifact_prefix={tmp_path}/",
        ],
        cwd=REPO, capture_output=True, text=True, timeout=200,
    )  # fmt: skip
    crashes = sorted(tmp_path.glob("crash-*")) + sorted(tmp_path.glob("timeout-*"))
    shown = [f"{c.name}: {c.read_bytes()[:200]!r}" for c in crashes]
    assert run.returncode == 0 and not crashes, "\n".join([*shown, run.stderr[-3000:]])
