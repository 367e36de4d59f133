"""Markdown tables, the one writer behind every report's tables (``detect eval``'s, the BOP
scores', ``benchmarks/paper_tables.py``'s)."""
from __future__ import annotations


def md_table(head: list, rows: list, align: str = "---") -> str:
    """A Markdown table: ``head`` (column names), ``rows`` (lists of cells, each written with
    ``str``), ``align`` the separator cell of every column (``"---"`` left, ``"---:"`` right).
    Returns the lines, each ended by a newline."""
    out = ["| " + " | ".join(str(h) for h in head) + " |", "|" + f"{align}|" * len(head)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"
