"""The report as content, before any format: a title page and sections of text blocks
(sentences, lists, tables) and figures. HTML and PDF are both rendered from it, so they
carry the same content."""

from __future__ import annotations

import html
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Text:
    """A paragraph."""

    text: str


@dataclass(frozen=True)
class Item:
    """One entry of a list: a key phrase (bold), its text, a note (advice, in italics)."""

    strong: str
    text: str
    note: str = ""


@dataclass(frozen=True)
class Items:
    lead: str
    items: tuple[Item, ...]


@dataclass(frozen=True)
class Table:
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


Block = Text | Items | Table


@dataclass
class Section:
    heading: str
    blocks: list[Block] = field(default_factory=list)
    images: list = field(default_factory=list)  # (name, matplotlib Figure)


@dataclass
class Report:
    title: str
    facts: list[tuple[str, str]] = field(default_factory=list)  # the title page: trace, date …
    sections: list[Section] = field(default_factory=list)

    def add(self, heading: str, blocks=(), images=()) -> None:
        self.sections.append(Section(heading, list(blocks), list(images)))

    @property
    def images(self) -> list:
        return [image for section in self.sections for image in section.images]


def block_html(block: Block) -> str:
    if isinstance(block, Text):
        return f"<p>{html.escape(block.text)}</p>"
    if isinstance(block, Items):
        entries = "".join(
            f"<li><b>{html.escape(i.strong)}</b> {html.escape(i.text)}"
            + (f" <i>{html.escape(i.note)}</i>" if i.note else "")
            + "</li>"
            for i in block.items
        )
        return f"<p>{html.escape(block.lead)}</p><ul>{entries}</ul>"
    head = "".join(f"<th>{html.escape(h)}</th>" for h in block.header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in block.rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def block_lines(block: Block) -> list[tuple[str, str]]:
    """The block as (style, line) pairs for a text page: style "text", "item" or "mono"."""
    if isinstance(block, Text):
        return [("text", block.text)]
    if isinstance(block, Items):
        lines = [("text", block.lead)]
        for i in block.items:
            note = f" {i.note}" if i.note else ""
            lines.append(("item", f"{i.strong} {i.text}{note}"))
        return lines
    widths = [
        max(len(block.header[k]), *(len(row[k]) for row in block.rows))
        for k in range(len(block.header))
    ]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [("mono", fmt.format(*block.header)), ("mono", "  ".join("-" * w for w in widths))]
    lines += [("mono", fmt.format(*row)) for row in block.rows]
    return lines
