"""Markdown tables of every frame and signal in dbc/mowerd.dbc, for docs/can.md.

``python -m dbc.reference`` rewrites the table between the markers in
docs/can.md; ``--check`` exits 1 when the document does not match the DBC.
"""

from __future__ import annotations

import argparse
import sys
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


def updated_doc(text: str, db: Database) -> str:
    block = f"{BEGIN}\n{frame_tables(db)}\n{END}"
    if BEGIN in text and END in text:
        before, rest = text.split(BEGIN, 1)
        return before + block + rest.split(END, 1)[1]
    return text.rstrip("\n") + "\n\n" + block + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dbc.reference",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report a stale docs/can.md")
    args = parser.parse_args(argv)
    current = DOC_PATH.read_text() if DOC_PATH.exists() else "# CAN\n"
    wanted = updated_doc(current, load_database())
    if args.check:
        if current != wanted:
            print(f"{DOC_PATH}: out of date (run python -m dbc.reference)", file=sys.stderr)
        return int(current != wanted)
    if current != wanted:
        DOC_PATH.write_text(wanted)
        print(f"wrote {DOC_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
