"""A cell file read as YAML in bounded time and memory, every problem a ``SourceError`` with
its line: a size limit, strict UTF-8, a nesting limit, aliases limited by what they expand
to (no anchor bomb, no recursive alias), no key given twice in one mapping, and none of
YAML 1.1's sexagesimal numbers (``1:30`` read as 90).

``read_source(path)`` → (data, lines): the plain Python data and the line of every key path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml
from yaml.constructor import ConstructorError, SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

MAX_BYTES = 1 << 20  # a cell file is a few KiB; a MiB is plenty
MAX_DEPTH = 32  # nesting of mappings and lists
MAX_NODES = 20_000  # nodes after aliases are expanded (the anchor-bomb bound)

KeyPath = tuple[str | int, ...]


class SourceError(ValueError):
    """The file cannot be read as a cell file's YAML: one line, where and what."""

    def __init__(self, line: int, text: str):
        self.line, self.text = line, text
        super().__init__(f"{line}: {text}")


class _Loader(yaml.SafeLoader):  # type: ignore[misc]  # PyYAML has no types here
    """PyYAML's safe loader with the bounds above checked while the nodes are composed."""

    def __init__(self, text: str):
        super().__init__(text)
        self._depth = 0
        self._open: set[str] = set()  # anchors whose node is still being composed
        self._weight: dict[int, int] = {}  # id(node) → values it expands to
        self._height: dict[int, int] = {}  # id(node) → nesting it expands to
        self._nodes = 0

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        event = self.peek_event()
        line = event.start_mark.line + 1
        if isinstance(event, yaml.AliasEvent):
            if event.anchor in self._open:
                raise SourceError(line, f"alias *{event.anchor} refers to itself")
            node = super().compose_node(parent, index)
            self._count(self._weight.get(id(node), 1), line)
            return node
        if self._depth >= MAX_DEPTH:
            raise SourceError(line, f"nested deeper than {MAX_DEPTH} levels")
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            self._open.add(anchor)
        self._depth += 1
        before = self._nodes
        self._count(1, line)
        node = super().compose_node(parent, index)
        self._weight[id(node)] = self._nodes - before
        self._height[id(node)] = height = 1 + max(
            (self._height.get(id(child), 1) for child in _children(node)), default=0
        )
        if height > MAX_DEPTH:  # an alias to a deep node inside a deep node
            raise SourceError(line, f"nested deeper than {MAX_DEPTH} levels (aliases expanded)")
        self._depth -= 1
        self._open.discard(anchor or "")
        return node

    def _count(self, weight: int, line: int) -> None:
        self._nodes += weight
        if self._nodes > MAX_NODES:
            raise SourceError(
                line,
                f"the document expands to more than {MAX_NODES} values (an alias repeats "
                "all its anchor holds); write the values out, or use fewer aliases",
            )

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # "<<: *defaults" and then a key of its own is an override
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    raise ConstructorError(
                        None, None, "a key must be text or a number", key_node.start_mark
                    ) from None
                if first is not None:
                    raise ConstructorError(
                        None,
                        None,
                        f"key {key!r} is given twice in one mapping (first on line {first}); "
                        "keep one",
                        key_node.start_mark,
                    )
                seen[key] = key_node.start_mark.line + 1
        out: dict[Any, Any] = super().construct_mapping(node, deep=deep)
        return out


def _children(node: Node) -> list[Node]:
    if isinstance(node, SequenceNode):
        return list(node.value)
    if isinstance(node, MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def _no_sexagesimal(kind: str) -> Callable[[SafeConstructor, ScalarNode], Any]:
    base = getattr(SafeConstructor, f"construct_yaml_{kind}")

    def construct(self: SafeConstructor, node: ScalarNode) -> Any:
        if ":" in str(node.value):
            raise ConstructorError(
                None,
                None,
                f"{node.value} is a YAML 1.1 base-60 number (1:30 reads as 90); write the "
                "number itself (e.g. 90), or quote it if it is text",
                node.start_mark,
            )
        return base(self, node)

    return construct


for _kind in ("int", "float"):
    _Loader.add_constructor(f"tag:yaml.org,2002:{_kind}", _no_sexagesimal(_kind))


def _line_of(text: str, position: int) -> int:
    return text.count("\n", 0, max(0, position)) + 1


def _lines(node: Node | None, path: KeyPath, out: dict[KeyPath, int]) -> None:
    """The line of every key path (list items by index); aliases are walked again, within
    the node budget the loader enforced."""
    if isinstance(node, MappingNode):
        for key, value in node.value:
            if isinstance(key, ScalarNode):
                p = (*path, key.value)
                out.setdefault(p, key.start_mark.line + 1)
                _lines(value, p, out)
    elif isinstance(node, SequenceNode):
        for i, item in enumerate(node.value):
            out.setdefault((*path, i), item.start_mark.line + 1)
            _lines(item, (*path, i), out)


def non_finite(data: Any, path: KeyPath = ()) -> list[KeyPath]:
    """The key paths of every NaN or infinity in the data (``.nan``, ``.inf``)."""
    if isinstance(data, float) and not math.isfinite(data):
        return [path]
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in non_finite(v, (*path, k))]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in non_finite(v, (*path, i))]
    return []


def read_source(path: Path) -> tuple[Any, dict[KeyPath, int]]:
    """(data, lines) of one cell file; ``SourceError`` for anything that is not YAML we
    accept, ``OSError`` when the file cannot be read."""
    with open(path, "rb") as f:
        raw = f.read(MAX_BYTES + 1)
    if len(raw) > MAX_BYTES:
        raise SourceError(0, f"larger than {MAX_BYTES // 1024} KiB; a cell file is a few KiB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SourceError(
            raw.count(b"\n", 0, exc.start) + 1,
            f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
            "a cell file is YAML text",
        ) from None
    loader = None
    try:
        loader = _Loader(text)
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except SourceError:
        raise
    except yaml.reader.ReaderError as exc:
        raise SourceError(_line_of(text, exc.position), f"not YAML text: {exc.reason}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else 0
        problem = exc.problem or exc.context or "cannot be read"
        raise SourceError(line, f"not valid YAML: {problem}") from None
    except yaml.YAMLError as exc:
        raise SourceError(0, f"not valid YAML: {exc}") from None
    finally:
        if loader is not None:
            loader.dispose()
    lines: dict[KeyPath, int] = {}
    _lines(node, (), lines)
    return data, lines
