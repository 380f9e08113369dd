"""The users' documents: self-contained (nothing points outside the repository), their
links resolve, and docs/cli-json.md names every field the commands print."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "vsd" / "examples" / "example-trace.csv"
# what only the team has, outside the repository
OUTSIDE = re.compile(r"\.\./shared|shared/(protocols|contracts|seed)|GUIDE\.md|\bseed/")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".yaml", ".yml", ".src", ".dat", ".sh", ""}


def tracked_files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=False
    ).stdout.split()
    if not out:  # not a git checkout (an sdist): every file
        return [p for p in REPO.rglob("*") if p.is_file() and ".venv" not in p.parts]
    return [REPO / name for name in out if (REPO / name).is_file()]


def test_no_file_points_outside_the_repository():
    offenders = []
    for path in tracked_files():
        if path.suffix not in TEXT_SUFFIXES or path == Path(__file__).resolve():
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        for number, line in enumerate(text.splitlines(), start=1):
            if OUTSIDE.search(line):
                offenders.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


def markdown_files() -> list[Path]:
    return [REPO / "README.md", REPO / "CONTRIBUTING.md", *sorted((REPO / "docs").rglob("*.md"))]


@pytest.mark.parametrize("doc", markdown_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_links_and_paths_in_documents_exist(doc):
    text = doc.read_text(encoding="utf-8")
    missing = []
    for target in re.findall(r"\]\(([^)#\s]+)", text):
        if "://" not in target and not (doc.parent / target).exists():
            missing.append(target)
    # `docs/...md` named in code spans (README, CONTRIBUTING) must exist too
    for target in re.findall(r"`(docs/[\w./-]+\.md)`", text):
        if not (REPO / target).exists():
            missing.append(target)
    assert not missing, f"{doc.name} names files that do not exist: {missing}"


def test_readme_credits_the_thesis():
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    for words in ("Philipp Roebroek", "Multi-Sensor Controlled", "Timișoara", "2009"):
        assert words in " ".join(readme.split()), words
    assert "Schiop" not in readme and "Zeller thesis" not in readme


def vsd_json(*args: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "vsd.cli.main", *args, "--json"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def section(title: str) -> str:
    text = (REPO / "docs" / "cli-json.md").read_text(encoding="utf-8")
    start = text.index(f"## `{title}")
    end = text.find("\n## ", start + 1)
    return text[start : end if end > 0 else None]


def documented(text: str) -> set[str]:
    """Field names: `name` or "name" (inside a JSON-like sketch)."""
    return set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", text)) | set(
        re.findall(r'"([A-Za-z_][A-Za-z0-9_]*)"', text)
    )


@pytest.mark.parametrize(
    ("title", "args", "nested"),
    [
        ("vsd identify", ("identify", str(EXAMPLE)), ("nominal", "disabled")),
        ("vsd compare", ("compare", str(EXAMPLE)), ("methods",)),
        ("vsd hysteresis", ("hysteresis", str(EXAMPLE)), ("per_speed",)),
        ("vsd check-config", ("check-config", str(REPO / "etc" / "cell-example.yaml")), ()),
    ],
)
def test_cli_json_documents_every_field(title, args, nested):
    output = vsd_json(*args)
    names = documented(section(title))
    fields = set(output)
    for key in nested:
        value = output[key]
        items = value if isinstance(value, list) else [value]
        for item in items:
            fields |= set(item) if isinstance(item, dict) else set()
    assert not fields - names, f"{title}: fields missing from docs/cli-json.md: {fields - names}"
