#!/usr/bin/env python3
"""Fails if files inside crates/core (or the crate source dir given) import each other in a circle.

A circle between files means neither can be read, tested or moved without
the other; the core keeps its shared words in `vocab` at the bottom so rooms
depend downwards only. Each `crate::`/`super::`/`self::` path in a file's
production code (comments, strings and `#[cfg(test)]` code left out) is an
edge to the file that defines the item, following `pub use` re-exports, so a
`mod.rs` that re-exports its children is not a circle by itself. Prints each
circle's files and one import that ties each pair; exit 1 if any.

Usage: scripts/check-core-imports.py [SRC_DIR]   (default crates/core/src)
"""

import os
import re
import sys

ROOT = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "..", "crates", "core", "src")


def strip_comments_and_strings(text):
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    if text[i] == "\n":
                        out.append("\n")
                    i += 1
        elif c == "r" and re.match(r'r#*"', text[i:i + 10]) and not (i and (text[i - 1].isalnum() or text[i - 1] == "_")):
            m = re.match(r'r(#*)"', text[i:])
            end = text.find('"' + m.group(1), i + len(m.group(0)))
            out.append('""')
            i = n if end < 0 else end + 1 + len(m.group(1))
        elif c == '"':
            i += 1
            while i < n and text[i] != '"':
                i += 2 if text[i] == "\\" else 1
            out.append('""')
            i += 1
        elif c == "'" and re.match(r"'(\\.|[^\\'])'", text[i:i + 4]) or (c == "'" and re.match(r"'\\u\{[0-9a-fA-F]+\}'", text[i:i + 12])):
            m = re.match(r"'(\\u\{[0-9a-fA-F]+\}|\\.|[^\\'])'", text[i:])
            out.append("' '")
            i += len(m.group(0))
        else:
            out.append(c)
            i += 1
    return "".join(out)


def drop_test_code(text):
    """Removes `#[cfg(test)]` items (inline test modules, test-only fns)."""
    while True:
        m = re.search(r"#\[cfg\(test\)\]\s*", text)
        if not m:
            return text
        j = m.end()
        # the item ends at its matching `}` or, for `mod x;` / `use ...;`, at `;`
        k, depth = j, 0
        while k < len(text):
            if text[k] == "{":
                depth += 1
            elif text[k] == "}":
                depth -= 1
                if depth == 0:
                    k += 1
                    break
            elif text[k] == ";" and depth == 0:
                k += 1
                break
            k += 1
        text = text[:m.start()] + text[k:]


def module_files(root):
    """Module path (tuple) -> file, for every file module under root."""
    mods = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            if not f.endswith(".rs"):
                continue
            rel = os.path.relpath(os.path.join(dirpath, f), root)
            parts = rel[:-3].split(os.sep)
            if parts == ["lib"] or parts == ["main"]:
                parts = []
            elif parts[-1] == "mod":
                parts = parts[:-1]
            mods[tuple(parts)] = os.path.join(dirpath, f)
    return mods


def test_only_modules(mods, sources):
    """Files declared only under `#[cfg(test)] mod NAME;`."""
    out = set()
    for path, raw in sources.items():
        for m in re.finditer(r"#\[cfg\(test\)\]\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;", raw):
            out.add(path + (m.group(1),))
    # and everything beneath them
    return {p for p in mods if any(p[:len(t)] == t for t in out)}


def split_top(s):
    parts, depth, cur = [], 0, []
    for c in s:
        if c == "{":
            depth += 1
        elif c == "}":
            depth -= 1
        if c == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(c)
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]


def expand_use_tree(tree, prefix=()):
    """`a::{b, c::{d as e}, self}` -> [(path, alias)]."""
    tree = tree.strip()
    m = re.match(r"^(.*?)::\{(.*)\}$", tree, re.S) or (re.match(r"^\{(.*)\}$", tree, re.S) and None)
    if tree.startswith("{") and tree.endswith("}"):
        out = []
        for part in split_top(tree[1:-1]):
            out += expand_use_tree(part, prefix)
        return out
    if m:
        head = tuple(x.strip() for x in m.group(1).split("::") if x.strip())
        out = []
        for part in split_top(m.group(2)):
            out += expand_use_tree(part, prefix + head)
        return out
    alias = None
    am = re.match(r"^(.*?)\s+as\s+(\w+)$", tree, re.S)
    if am:
        tree, alias = am.group(1), am.group(2)
    segs = tuple(x.strip() for x in tree.split("::") if x.strip())
    if segs and segs[-1] == "self":
        segs = segs[:-1]
    path = prefix + segs
    return [(path, alias or (path[-1] if path else None))]


def absolute(path, here):
    """A path as written in module `here` -> crate-absolute, or None."""
    if not path:
        return None
    if path[0] == "crate":
        return path[1:]
    if path[0] == "self":
        return here + path[1:]
    if path[0] == "super":
        base = list(here)
        i = 0
        while i < len(path) and path[i] == "super":
            base = base[:-1]
            i += 1
        return tuple(base) + path[i:]
    return None


class Crate:
    def __init__(self, root):
        self.mods = module_files(root)
        raw = {p: open(f, encoding="utf-8").read() for p, f in self.mods.items()}
        clean = {p: strip_comments_and_strings(t) for p, t in raw.items()}
        self.tests = test_only_modules(self.mods, clean)
        self.code = {p: drop_test_code(t) for p, t in clean.items()}
        self.defs, self.reexports, self.globs, self.uses = {}, {}, {}, {}
        for p, t in self.code.items():
            self.defs[p] = set(re.findall(
                r"\b(?:struct|enum|fn|trait|type|const|static|union|mod)\s+(\w+)", t))
            self.defs[p] |= set(re.findall(r"macro_rules!\s*(\w+)", t))
            self.reexports[p], self.globs[p], self.uses[p] = {}, [], []
            for m in re.finditer(r"(\bpub(?:\([^)]*\))?\s+)?\buse\s+([^;]+);", t):
                for path, alias in expand_use_tree(m.group(2)):
                    absp = absolute(path, p)
                    if absp is None:
                        continue
                    self.uses[p].append(absp)
                    if m.group(1):
                        if alias == "*":
                            self.globs[p].append(absp[:-1])
                        elif alias:
                            self.reexports[p][alias] = absp
            # paths used in code outside `use` items
            body = re.sub(r"\buse\s+[^;]+;", "", t)
            for m in re.finditer(r"\b(?:crate|super|self)(?:\s*::\s*\w+)+", body):
                segs = tuple(s.strip() for s in m.group(0).split("::"))
                absp = absolute(segs, p)
                if absp is not None:
                    self.uses[p].append(absp)

    def resolve(self, path, depth=0):
        """Crate-absolute path -> the module (file) that defines it."""
        if depth > 12:
            return None
        k = len(path)
        while k > 0 and tuple(path[:k]) not in self.mods:
            k -= 1
        mod, rest = tuple(path[:k]), path[k:]
        if not rest or rest[0] == "*":
            return mod
        name = rest[0]
        if name in self.defs.get(mod, ()):
            return mod
        if name in self.reexports.get(mod, {}):
            target = self.reexports[mod][name]
            return self.resolve(tuple(target) + tuple(rest[1:]), depth + 1)
        for g in self.globs.get(mod, []):
            r = self.resolve(tuple(g) + tuple(rest), depth + 1)
            if r is not None and r != g:
                return r
        return mod

    def edges(self):
        out = {p: {} for p in self.mods if p not in self.tests}
        for p in out:
            for use in self.uses[p]:
                target = self.resolve(use)
                if target is None or target == p or target in self.tests or target not in out:
                    continue
                out[p].setdefault(target, "::".join(("crate",) + tuple(use)))
        return out


def circles(edges):
    """Tarjan's strongly connected components with more than one file."""
    index, low, stack, on, comps, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return comps


def main():
    crate = Crate(ROOT)
    edges = crate.edges()
    name = lambda p: os.path.relpath(crate.mods[p], ROOT)
    comps = circles(edges)
    if not comps:
        print(f"{os.path.relpath(ROOT)}: no import circle between {len(edges)} files")
        return 0
    for comp in comps:
        print("import circle: " + ", ".join(name(p) for p in comp), file=sys.stderr)
        members = set(comp)
        for p in comp:
            for t, via in sorted(edges[p].items()):
                if t in members:
                    print(f"  {name(p)} -> {name(t)} ({via})", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
