"""Markdown tables of every frame and signal in dbc/mowerd.dbc, for docs/can.md.

``python -m dbc.reference`` rewrites the table between the markers in
docs/can.md; ``--check`` exits 1 when the document does not match the DBC.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from cantools.database.can import Database, Message

from dbc import load_database

DOC_PATH = Path(__file__).resolve().parents[1] / "docs" / "can.md"
BEGIN = "<!-- BEGIN frame tables (python -m dbc.reference) -->"
END = "<!-- END frame tables -->"


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _data_id(msg: Message) -> str:
    attr = msg.dbc.attributes.get("E2EDataID") if msg.dbc is not None else None
    return f"0x{int(attr.value):02X}" if attr is not None else "-"


def frame_tables(db: Database) -> str:
    """A frame overview table and one signal table for all frames."""
    out = ["| frame | ID | DLC | cycle (ms) | sender | receivers | E2E data ID | purpose |",
           "|---|---|---|---|---|---|---|---|"]
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        receivers = sorted({r for s in m.signals for r in s.receivers})
        out.append(f"| `{m.name}` | 0x{m.frame_id:03X} | {m.length} | {m.cycle_time} | "
                   f"{', '.join(m.senders)} | {', '.join(receivers)} | {_data_id(m)} | "
                   f"{_cell(m.comment)} |")
    out += ["", "| frame | signal | start bit | bits | signed | scale | range | unit | "
            "values | comment |", "|---|---|---|---|---|---|---|---|---|---|"]
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        for s in m.signals:
            values = ", ".join(f"{int(k)} {v}" for k, v in (s.choices or {}).items())
            out.append(f"| `{m.name}` | `{s.name}` | {s.start} | {s.length} | "
                       f"{'yes' if s.is_signed else 'no'} | {s.scale:g} | "
                       f"{s.minimum:g} .. {s.maximum:g} | {_cell(s.unit or '')} | "
                       f"{_cell(values)} | {_cell(s.comment)} |")
    return "\n".join(out)


def replace_block(text: str, begin: str, end: str, body: str) -> str:
    """``text`` with the generated block between the ``begin``/``end`` markers replaced by
    ``body`` (the block appended when the markers are absent)."""
    block = f"{begin}\n{body}\n{end}"
    head, found, rest = text.partition(begin)
    if found and end in rest:
        return head + block + rest.partition(end)[2]
    return text.rstrip("\n") + "\n\n" + block + "\n"


def updated_doc(text: str, db: Database) -> str:
    return replace_block(text, BEGIN, END, frame_tables(db))


def doc_main(argv: list[str] | None, *, prog: str, description: str, doc: Path,
             wanted: Callable[[str], str], empty: str) -> int:
    """The command line of a generated doc: rewrite ``doc`` as ``wanted(current)`` (``empty``
    when it does not exist), or with ``--check`` only report that it is out of date (exit 1)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--check", action="store_true", help=f"only report a stale {doc.name}")
    args = parser.parse_args(argv)
    current = doc.read_text() if doc.exists() else empty
    text = wanted(current)
    if args.check:
        if current != text:
            print(f"{doc}: out of date (run {prog})", file=sys.stderr)
        return int(current != text)
    if current != text:
        doc.write_text(text)
        print(f"wrote {doc}")
    return 0


def main(argv: list[str] | None = None) -> int:
    return doc_main(argv, prog="python -m dbc.reference", description=__doc__.splitlines()[0],
                    doc=DOC_PATH, wanted=lambda text: updated_doc(text, load_database()),
                    empty="# CAN\n")


if __name__ == "__main__":
    sys.exit(main())
