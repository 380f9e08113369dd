"""The published JSON Schema of a cell file: the shipped one is the generated one, every
shipped cell file validates against it and names it for an editor's language server, and
it refuses what load_config refuses for its shape (a typo'd key, a wrong kind)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jsonschema
import pytest
import yaml

from vsd.cli.main import main
from vsd.config import json_schema, load_config

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "etc" / "cell.schema.json"
CELL_FILES = sorted(
    p
    for folder in (ROOT / "etc", ROOT / "vsd" / "data")
    for p in folder.glob("*.yaml")
    if re.search(r"^cell:", p.read_text(), re.M)
)
LANGUAGE_SERVER = re.compile(r"^# yaml-language-server: \$schema=(\S+)$", re.M)


def test_the_shipped_schema_is_the_generated_one(capsys):
    assert json.loads(SHIPPED.read_text()) == json_schema(), "run: vsd config-schema > etc/…"
    assert main(["config-schema"]) == 0
    assert json.loads(capsys.readouterr().out) == json_schema()
    jsonschema.Draft202012Validator.check_schema(json_schema())


def test_there_are_shipped_cell_files():
    assert {p.name for p in CELL_FILES} >= {"cell-example.yaml", "cell-simulated.yaml"}


@pytest.mark.parametrize("path", CELL_FILES, ids=[p.name for p in CELL_FILES])
def test_every_shipped_cell_file_validates_and_names_the_schema(path):
    text = path.read_text()
    jsonschema.validate(yaml.safe_load(text), json.loads(SHIPPED.read_text()))
    load_config(path)
    (target,) = LANGUAGE_SERVER.findall(text)
    assert json.loads((path.parent / target).read_text()) == json_schema()


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("cycle: 0.004", "cycle: 0.005"),
        ("mode: relative", "mode: relativ"),
        ("transport: udp", "transport: udp\n    colour: red"),
        ("kind: gocator", "kind: lidar"),
        ("gain: 0.5", "gain: 2"),
        ("train: [X, Y, Z, A]", "train: [X, Q]"),
    ],
)
def test_the_schema_catches_what_an_editor_should_flag(old, new):
    text = (ROOT / "etc" / "cell-example.yaml").read_text()
    assert old in text
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(yaml.safe_load(text.replace(old, new)), json_schema())
