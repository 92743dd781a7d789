#!/usr/bin/env python3
"""The longest functions of the project's code, in lines (``def`` to its last line).

    .ci/longest_functions.py                 the working tree
    .ci/longest_functions.py --rev main      as committed on main (read with git show)
    .ci/longest_functions.py -n 20 daemon    20 rows, daemon/ only

Decorators are not counted; a nested function counts on its own and inside its parent.
"""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("daemon", "drivers", "dbc", "hil")  # the product; not tests/, not benchmarks/


def sources(rev: str | None, tops: list[str]) -> dict[str, str]:
    """{path: text} of every .py file under ``tops``, at ``rev`` or in the working tree."""
    if rev is None:
        return {str(p.relative_to(ROOT)): p.read_text()
                for top in tops for p in sorted((ROOT / top).rglob("*.py"))}
    names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "-r", "--name-only", rev, "--",
                            *tops], check=True, capture_output=True, text=True).stdout.split()
    return {name: subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{name}"], check=True,
                                 capture_output=True, text=True).stdout
            for name in names if name.endswith(".py")}


def functions(files: dict[str, str]) -> list[tuple[int, str, str]]:
    """(lines, qualified name, path:line) of every function and method."""
    found = []
    for path, text in files.items():
        tree = ast.parse(text, path)
        stack: list[tuple[ast.AST, str]] = [(tree, "")]
        while stack:
            node, prefix = stack.pop()
            for child in ast.iter_child_nodes(node):
                name = getattr(child, "name", "")
                if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                    assert child.end_lineno is not None
                    found.append((child.end_lineno - child.lineno + 1, prefix + name,
                                  f"{path}:{child.lineno}"))
                stack.append((child, prefix + name + "." if name else prefix))
    return sorted(found, key=lambda f: (-f[0], f[1]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tops", nargs="*", default=list(SOURCES), help="folders to read")
    parser.add_argument("--rev", help="a git revision instead of the working tree")
    parser.add_argument("-n", type=int, default=10, help="rows (default 10)")
    args = parser.parse_args(argv)
    rows = functions(sources(args.rev, args.tops))[:args.n]
    width = max((len(name) for _, name, _ in rows), default=0)
    print(f"| lines | {'function':<{width}} | where |")
    print(f"|---:|{'-' * (width + 2)}|---|")
    for lines, name, where in rows:
        print(f"| {lines} | {name:<{width}} | {where} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
