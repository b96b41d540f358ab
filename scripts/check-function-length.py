#!/usr/bin/env python3
"""No production function over 150 lines (`just purity`).

A long function hides the parts a name would explain; past 150 lines it is
split. Counts each `fn` from its signature to its closing brace, in every
crate's `src/` (tests, benches, examples, fuzz targets and `#[cfg(test)]`
modules left out: a test reads top to bottom). A data table is made data (a
const table), not exempted. Prints the offenders and exits 1, or says how
many functions it read.
"""
import pathlib
import re
import sys

LIMIT = 150
ROOT = pathlib.Path(__file__).resolve().parent.parent
SKIP = ("target", "tests", "benches", "examples", "fuzz")
FN = re.compile(r"\s*(pub(\([^)]*\))?\s+)?(async\s+)?(const\s+)?(unsafe\s+)?fn\s+(\w+)")


def functions(path):
    lines = path.read_text().split("\n")
    end = next((i for i, l in enumerate(lines) if re.match(r"\s*#\[cfg\(test\)\]", l)), len(lines))
    i = 0
    while i < end:
        m = FN.match(lines[i])
        if not m:
            i += 1
            continue
        depth, started, j = 0, False, i
        while j < len(lines):
            for ch in lines[j]:
                if ch == "{":
                    depth, started = depth + 1, True
                elif ch == "}":
                    depth -= 1
            if started and depth == 0:
                break
            if not started and lines[j].rstrip().endswith(";"):
                break
            j += 1
        yield m.group(6), i + 1, j - i + 1
        i = j + 1 if started else i + 1


def main():
    long, read = [], 0
    for path in sorted(ROOT.rglob("*.rs")):
        rel = path.relative_to(ROOT)
        if any(part in SKIP for part in rel.parts) or "src" not in rel.parts:
            continue
        for name, line, n in functions(path):
            read += 1
            if n > LIMIT:
                long.append(f"{rel}:{line}: {name} is {n} lines (limit {LIMIT})")
    if long:
        print("\n".join(long))
        sys.exit(1)
    print(f"no production function over {LIMIT} lines among {read}")


if __name__ == "__main__":
    main()
