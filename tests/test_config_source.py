"""A cell file that is not a cell file: every one is a ConfigError naming file and line, in
bounded time and memory (issue 17's reproducers), and arbitrary text gives nothing else."""

from __future__ import annotations

import tracemalloc

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.test_config import GOOD
from vsd.config import ConfigError, load_config

BOMB = "".join(
    f"{name}: &{name} [{', '.join([f'*{prev}'] * 9 if prev else ['lol'] * 9)}]\n"
    for prev, name in zip(["", *"abcdefgh"], "abcdefghi", strict=False)
)

CASES = [
    ("not UTF-8", b"cell: {name: \xff\xfe}\n", 1, "not UTF-8"),
    ("binary", bytes(range(256)) * 4, 2, "not UTF-8"),  # byte 0x80 is after the first \n
    ("a NUL", b"cell: {name: a\x00}\n", 1, "not YAML text"),
    ("a top-level list", b"- cell\n- robot\n", 1, "must be a mapping of keys"),
    ("a top-level text", b"just words\n", 1, "must be a mapping of keys"),
    ("a section as a list", GOOD.replace("cell: {name: test}", "cell: [a]").encode(), 1, "cell"),
    ("a section as text", GOOD.replace("cell: {name: test}", "cell: x").encode(), 1, "cell"),
    ("sensors as a list", GOOD.replace("sensors:", "sensors: [l1, l2]\nx:").encode(), 5, "list"),
    ("signals as text", GOOD.replace("\nsignals:", "\nsignals: x\ny:").encode(), 8, "text"),
    ("a sensor as text", GOOD.replace("{kind: optoncdt, url: /dev/ttyUSB1}", "x").encode(), 7, ""),
    ("a recursive alias", b"cell: &a [*a]\n", 1, "refers to itself"),
    ("a recursive mapping", b"cell: &a {name: *a}\n", 1, "refers to itself"),
    ("3000 nested [", b"cell: " + b"[" * 3000, 1, "nested deeper"),
    ("3000 nested {", b"cell: " + b"{a: " * 3000, 1, "nested deeper"),
    ("an anchor bomb", BOMB.encode(), 5, "expands to more than"),  # 9⁵ > 20,000
    ("a key that is a list", b"? [a]\n: 1\n", 1, "a key must be text"),
    ("a number as a key", GOOD.replace("window: 3", "1: 3").encode(), 10, "a key must be text"),
    ("a list as the link", GOOD.replace("link: 3964r", "link: []").encode(), 3, "robot.link"),
    ("an undefined alias", b"cell: *nothing\n", 1, "not valid YAML"),
    ("unclosed", b"cell: {name: [unclosed\n", 2, "not valid YAML"),
    ("a tag", b"cell: !!python/object:os.system {}\n", 1, "not valid YAML"),
]


@pytest.mark.parametrize(("name", "raw", "line", "what"), CASES, ids=[c[0] for c in CASES])
def test_a_broken_file_is_one_clear_error_with_its_line(tmp_path, name, raw, line, what):
    path = tmp_path / "cell.yaml"
    path.write_bytes(raw)
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError) as raised:
            load_config(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 << 20  # bounded: the 9-level bomb would build 43 million entries
    problems = raised.value.problems
    assert problems and all(p.startswith(f"{path}:") for p in problems)
    assert any(what in p for p in problems), problems
    assert int(problems[0].split(":")[1]) == line, problems


def test_a_file_larger_than_a_cell_file_is_refused_unread(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text(GOOD + "#" * (2 << 20) + "\n")
    with pytest.raises(ConfigError, match=r"cell.yaml:1: larger than 1024 KiB"):
        load_config(path)


def test_a_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot be read"):
        load_config(tmp_path / "nothing.yaml")


def test_aliases_within_the_budget_and_merge_keys_still_work(tmp_path):
    path = tmp_path / "cell.yaml"
    text = GOOD.replace(
        "  l2: {kind: optoncdt, url: /dev/ttyUSB1}",
        "  l2: &laser {kind: optoncdt, url: /dev/ttyUSB1}\n  l3: {<<: *laser, url: /dev/ttyUSB2}",
    ).replace("  b: {sensor: l2", "  c: {sensor: l3, evaluation: distance}\n  b: {sensor: l2")
    path.write_text(text)
    assert load_config(path).sensors["l3"].url == "/dev/ttyUSB2"


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.text(max_size=300) | st.binary(max_size=300).map(lambda b: b.decode("latin-1")))
def test_arbitrary_text_gives_a_config_error_or_a_config(tmp_path, text):
    path = tmp_path / "cell.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    try:
        load_config(path)
    except ConfigError as exc:
        assert exc.problems and all(p.startswith(f"{path}:") for p in exc.problems)


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.integers(0, len(GOOD) - 1), st.text(max_size=12))
def test_a_mangled_good_file_gives_a_config_error_or_a_config(tmp_path, at, insert):
    path = tmp_path / "cell.yaml"
    path.write_text(GOOD[:at] + insert + GOOD[at:])
    try:
        load_config(path)
    except ConfigError as exc:
        assert exc.problems and all(p.startswith(f"{path}:") for p in exc.problems)
