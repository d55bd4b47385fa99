"""Metric tables that fit 80 columns: one block per class, wrapped by class, never by cell.

Each class is a row of right-aligned numbers under a header line. The name column is as
wide as the longest name that fits beside the numbers; a longer name takes a line of its
own with the class's numbers on the next (indented) line, so no number is ever split or
squeezed whatever the terminal or log width.
"""

from __future__ import annotations

from rich.text import Text

WIDTH = 80
GAP = 2  # spaces between columns


def class_table(
    title: str,
    name_header: str,
    columns: list[str],
    rows: list[tuple[str, list[str]]],
    bold: frozenset[str] = frozenset(),
    width: int = WIDTH,
) -> Text:
    """`rows` of (class name, one cell per column) as a Text of lines <= `width` chars."""
    widths = [max([len(c), *(len(r[1][i]) for r in rows)]) for i, c in enumerate(columns)]
    numbers = sum(w + GAP for w in widths)
    longest = max([len(name_header), *(len(name) for name, _ in rows)])
    name_w = max(len(name_header), min(longest, width - numbers))

    def cells(values: list[str]) -> str:
        return "".join(" " * GAP + v.rjust(w) for v, w in zip(values, widths, strict=True))

    lines: list[tuple[str, str]] = [(title[:width], "bold")]
    lines.append((name_header.ljust(name_w) + cells(columns), "bold"))
    for name, values in rows:
        style = "bold" if name in bold else ""
        if len(name) > name_w:  # the class wraps: its name, then its numbers
            lines += [(name[:width], style), (" " * name_w + cells(values), style)]
        else:
            lines.append((name.ljust(name_w) + cells(values), style))
    text = Text()
    for line, style in lines:
        text.append(line.rstrip() + "\n", style=style)  # a blank line follows the table
    return text
