#!/usr/bin/env python3
"""Fails when two Rust source files of the workspace use each other's items, directly or
through a cycle of files.

A file uses another when it names a path into it: `use crate::a::b`, `crate::a::f()`,
`super::X`, `self::x::Y`, or `child::Z` / `use child::Z` for a module it declares. Declaring a
module (`mod child;`) is not a use. A path resolves to the file of its longest module prefix
(`crate::report::Row` -> `report.rs`, `crate::EvalError` -> the crate root); a path into the
file itself (its own inline `mod tests`, say) is no edge. Comments and string literals are
skipped. Not seen: inherent methods (called without a path, so a method defined in one file
and called in another makes no edge: keep such calls one-way by hand) and the items behind a
glob re-export (`pub use a::*`; a path through it uses the re-exporting file).

Every crate of every package is walked from its roots (`src/lib.rs`, `src/main.rs`,
`src/bin/*.rs`, `tests/*.rs`, `benches/*.rs`, `examples/*.rs`, `build.rs`) through its `mod`
declarations.

Usage: check_import_loops.py [PACKAGE_DIR ...]   (default: every package of the workspace this
script is in: the root package and `crates/*`). Runs a self-test on a small made-up crate
first. Exit status 1 on a loop, 2 on a bad argument.
"""

from __future__ import annotations

import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
SKIP_DIRS = {"target", ".git"}


def tokens(text: str) -> list[tuple[str, int]]:
    """Identifiers, `::` and the punctuation the walk needs, with line numbers; comments,
    strings and character literals dropped."""
    out: list[tuple[str, int]] = []
    i, n, line = 0, len(text), 1
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            i += 1
        elif text.startswith("//", i):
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
                    line += text[i] == "\n"
                    i += 1
        elif c == '"' or (c in "br" and re.match(r'(b?r#*"|b")', text[i:])):
            m = re.match(r'(b?)(r?)(#*)"', text[i:])
            raw, hashes = m.group(2), m.group(3)
            i += m.end()
            end = '"' + hashes
            while i < n:
                if not raw and text[i] == "\\":
                    line += text[i + 1 : i + 2] == "\n"
                    i += 2
                elif text.startswith(end, i):
                    i += len(end)
                    break
                else:
                    line += text[i] == "\n"
                    i += 1
        elif c == "'":
            # A character literal ('a', '\n', '\u{1F600}') or a lifetime ('a).
            if text[i + 1 : i + 2] == "\\":
                j = text.find("'", i + 2 if text[i + 2 : i + 3] != "'" else i + 3)
                i = j + 1
            elif text[i + 2 : i + 3] == "'":
                i += 3
            else:
                i += 1
        elif text.startswith("::", i):
            out.append(("::", line))
            i += 2
        elif c in "{};,*$!":
            out.append((c, line))
            i += 1
        else:
            m = IDENT.match(text, i)
            if m:
                out.append((m.group(0), line))
                i = m.end()
            else:
                i += 1
    return out


@dataclass
class File:
    path: Path
    module: tuple[str, ...]  # the module path inside its crate
    child_dir: Path  # where its `mod x;` files are
    toks: list[tuple[str, int]] = field(default_factory=list)


def module_file(directory: Path, name: str) -> Path | None:
    for p in (directory / f"{name}.rs", directory / name / "mod.rs"):
        if p.is_file():
            return p
    return None


def crate_files(root: Path) -> dict[tuple[str, ...], File]:
    """Every file module of the crate whose root file is `root`, by module path."""
    files: dict[tuple[str, ...], File] = {}
    todo = [File(root, (), root.parent)]
    while todo:
        f = todo.pop()
        if f.module in files:
            continue
        f.toks = tokens(f.path.read_text(encoding="utf-8"))
        files[f.module] = f
        inline: list[tuple[str, int]] = []  # (name, brace depth inside it)
        depth = 0
        t = f.toks
        for k, (w, _) in enumerate(t):
            if w == "{":
                depth += 1
            elif w == "}":
                depth -= 1
                if inline and depth < inline[-1][1]:
                    inline.pop()
            elif w == "mod" and k + 2 < len(t) and IDENT.fullmatch(t[k + 1][0]):
                name, nxt = t[k + 1][0], t[k + 2][0]
                if nxt == "{":
                    inline.append((name, depth + 1))
                elif nxt == ";":
                    scope = [s for s, _ in inline]
                    d = f.child_dir.joinpath(*scope)
                    p = module_file(d, name)
                    if p is not None:
                        child_dir = p.parent if p.name == "mod.rs" else p.parent / name
                        todo.append(File(p, f.module + tuple(scope) + (name,), child_dir))
    return files


def use_tree(
    t: list[tuple[str, int]], k: int, prefix: list[str], out: list[tuple[list[str], str]]
) -> int:
    """Parses the use tree at `t[k]` after `prefix`; appends each full path with the name it
    binds (`None` for a glob); returns the index after the tree."""
    path = list(prefix)
    while k < len(t):
        w = t[k][0]
        if w == "{":
            k += 1
            while k < len(t) and t[k][0] != "}":
                k = use_tree(t, k, path, out)
                if k < len(t) and t[k][0] == ",":
                    k += 1
            return k + 1
        if w == "*":
            out.append((path, None))
            return k + 1
        if w == "$":
            k += 1
            continue
        if IDENT.fullmatch(w):
            path.append(w)
            k += 1
            if k < len(t) and t[k][0] == "::":
                k += 1
                continue
            name = path[-2] if w == "self" and len(path) > 1 else w
            if k + 1 < len(t) and t[k][0] == "as":
                name = t[k + 1][0]
                k += 2
            out.append((path, name))
            return k
        break
    out.append((path, None))
    return k


def resolve(scope: list[str], segs: list[str], children: set[str]) -> tuple[str, ...] | None:
    """The absolute module path a path starts from, or None for an external crate's path."""
    if not segs:
        return None
    head, rest = segs[0], segs[1:]
    if head == "crate":
        base: list[str] = []
    elif head == "self":
        base = list(scope)
    elif head == "super":
        base = list(scope)
        while head == "super":
            if not base:
                return None
            base.pop()
            if not rest:
                break
            head, rest = rest[0], rest[1:]
            if head != "super":
                rest = [head] + rest
                break
    elif head in children:
        base, rest = list(scope), segs
    else:
        return None
    # `{self, ...}` in a use tree names the prefix itself.
    return tuple(base + [s for s in rest if s != "self"])


def scan(f: File):
    """Yields `(kind, data, line, scope)` for what the walk needs, in order: `("mod", name)`
    for a module declared, `("use", [(path, name)])` for a use declaration, `("path", segs)`
    for a path in code, `("macro", name)` for a `macro_rules!` definition; `scope` is the
    stack of inline modules around it."""
    t = f.toks
    inline: list[tuple[str, int]] = []
    depth, k = 0, 0
    while k < len(t):
        w, line = t[k]
        scope = tuple(s for s, _ in inline)
        if w == "{":
            depth += 1
        elif w == "}":
            depth -= 1
            if inline and depth < inline[-1][1]:
                inline.pop()
        elif w == "mod" and k + 2 < len(t) and IDENT.fullmatch(t[k + 1][0]):
            yield "mod", t[k + 1][0], line, scope
            if t[k + 2][0] == "{":
                inline.append((t[k + 1][0], depth + 1))
                depth += 1
                k += 3
                continue
        elif w == "macro_rules" and k + 2 < len(t) and t[k + 1][0] == "!":
            yield "macro", t[k + 2][0], line, scope
            k += 3
            continue
        elif w == "use" and (k == 0 or t[k - 1][0] != "::"):
            paths: list[tuple[list[str], str]] = []
            # `pub use`, `pub(crate) use`, `pub(super) use` (the tokens drop parentheses).
            public = (k > 0 and t[k - 1][0] == "pub") or (
                k > 1 and t[k - 2][0] == "pub" and t[k - 1][0] in ("crate", "super", "self")
            )
            k = use_tree(t, k + 1, [], paths)
            yield ("pubuse" if public else "use"), paths, line, scope
            continue
        elif IDENT.fullmatch(w) and k + 1 < len(t) and t[k + 1][0] == "::" and (
            k == 0 or t[k - 1][0] != "::"
        ):
            segs = [w]
            j = k + 1
            while j + 1 < len(t) and t[j][0] == "::" and IDENT.fullmatch(t[j + 1][0]):
                segs.append(t[j + 1][0])
                j += 2
            if j < len(t) and t[j][0] == "!":
                segs.append("!")
            yield "path", segs, line, scope
            k = j
            continue
        k += 1


def edges(files: dict[tuple[str, ...], File]) -> dict[Path, dict[Path, int]]:
    """file -> {file whose items it uses: first line}. A path through a re-export (`crate::X`
    where the root has `pub use a::X`) is a use of the file that defines `X`; the re-export
    itself (`pub use`, `pub(crate) use`) is no use: it is the module's interface, and whoever
    goes through it is counted against the defining file."""
    children: dict[tuple[str, ...], set[str]] = {}  # module path -> declared children
    imports: dict[Path, dict[str, tuple[str, ...] | None]] = {}  # file-level `use` names
    macros: dict[str, File] = {}
    scanned: dict[Path, list] = {}
    for f in files.values():
        items = list(scan(f))
        scanned[f.path] = items
        for kind, data, _, scope in items:
            if kind == "mod":
                children.setdefault(f.module + scope, set()).add(data)
            elif kind == "macro":
                macros.setdefault(data, f)
    for f in files.values():
        names: dict[str, tuple[str, ...] | None] = {}
        for kind, data, _, scope in scanned[f.path]:
            if kind in ("use", "pubuse") and not scope:
                for path, name in data:
                    if name is not None:
                        names[name] = resolve(list(f.module), path, children.get(f.module, set()))
        imports[f.path] = names

    def target(mod: tuple[str, ...], hops: int = 0) -> File | None:
        full = mod
        while mod not in files:
            mod = mod[:-1]
        g = files[mod]
        rest = full[len(mod) :]
        if rest and hops < 16 and rest[0] not in children.get(mod, set()):
            if rest[0] in imports[g.path]:
                again = imports[g.path][rest[0]]
                if again is None:
                    return None  # an external crate's item, re-exported
                return target(again + rest[1:], hops + 1)
        return g

    out: dict[Path, dict[Path, int]] = {f.path: {} for f in files.values()}
    for f in files.values():
        for kind, data, line, scope in scanned[f.path]:
            here = list(f.module + scope)
            kids = children.get(f.module + scope, set())
            found: list[File | None] = []
            if kind == "use":
                for path, _ in data:
                    mod = resolve(here, path, kids)
                    if mod is not None:
                        found.append(target(mod))
            elif kind == "path":
                segs = [s for s in data if s != "!"]
                if data[-1] == "!" and data[0] in ("crate", "$crate") and segs[-1] in macros:
                    found.append(macros[segs[-1]])  # `#[macro_export]` macros sit at the root
                else:
                    mod = resolve(here, segs, kids)
                    if mod is not None:
                        found.append(target(mod))
            for g in found:
                if g is not None and g.path != f.path:
                    out[f.path].setdefault(g.path, line)
    return out


def cycles(graph: dict[Path, dict[Path, int]]) -> list[list[Path]]:
    """The strongly connected components with more than one file (Tarjan, iterative)."""
    index: dict[Path, int] = {}
    low: dict[Path, int] = {}
    stack: list[Path] = []
    on: set[Path] = set()
    found: list[list[Path]] = []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on.add(nxt)
                    work.append((nxt, iter(graph.get(nxt, {}))))
                elif nxt in on:
                    low[v] = min(low[v], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def packages(root: Path) -> list[Path]:
    """The workspace's packages: the root package and `crates/*`."""
    found = [root] if (root / "src").is_dir() else []
    return found + sorted(p for p in (root / "crates").glob("*") if (p / "Cargo.toml").is_file())


def crate_roots(pkg: Path) -> list[Path]:
    out = []
    for rel in ("src/lib.rs", "src/main.rs", "build.rs"):
        if (pkg / rel).is_file():
            out.append(pkg / rel)
    for d in ("src/bin", "tests", "benches", "examples"):
        out.extend(sorted((pkg / d).glob("*.rs")))
        out.extend(sorted((pkg / d).glob("*/main.rs")))
    return out


def check(root: Path, pkgs: list[Path] | None = None, quiet: bool = False) -> list[str]:
    """The loops in the packages `pkgs` (default: every package of the workspace at `root`),
    each in words; empty when there is none."""
    problems = []
    seen: set[Path] = set()
    n_files = 0
    pkgs = packages(root) if pkgs is None else pkgs
    roots = [r for pkg in pkgs for r in crate_roots(pkg)]
    for r in roots:
        files = crate_files(r)
        n_files += len(files)
        seen.update(f.path.resolve() for f in files.values())
        graph = edges(files)
        for comp in cycles(graph):
            members = set(comp)
            lines = []
            for a in comp:
                for b, line in sorted(graph[a].items()):
                    if b in members:
                        lines.append(
                            f"    {a.relative_to(root)}:{line} uses {b.relative_to(root)}"
                        )
            problems.append(
                f"import loop in the crate of {r.relative_to(root)} between "
                + ", ".join(str(p.relative_to(root)) for p in comp)
                + ":\n"
                + "\n".join(lines)
            )
    if not quiet:
        unreached = [
            p
            for pkg in pkgs
            for d in ("src", "tests", "benches", "examples")
            for p in (pkg / d).rglob("*.rs")
            if not (set(p.relative_to(root).parts) & SKIP_DIRS) and p.resolve() not in seen
        ]
        for p in sorted(unreached):
            print(f"check_import_loops: note: {p.relative_to(root)} is in no crate", file=sys.stderr)
        print(
            f"check_import_loops: {n_files} files in {len(roots)} crates, "
            f"{len(problems)} import loops",
            file=sys.stderr,
        )
    return problems


def self_test() -> None:
    """A loop through `super::`, a use group and the crate root is found; a one-way crate, a
    re-export (at the root, or of a child that uses its parent), an exported macro and a file's
    own `mod tests` are not a loop."""
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        src = root / "src"
        (src / "a").mkdir(parents=True)
        (root / "Cargo.toml").write_text("[package]\n")
        (src / "lib.rs").write_text(
            "//! crate::b::X in a comment is no use\nmod a;\nmod b;\nmod c;\npub use a::A;\n"
            "pub use c::k;\nconst S: &str = \"crate::c::k\";\n"
        )
        # Through the root's re-export: c uses a, not lib.rs (which uses c).
        (src / "c.rs").write_text("pub fn k() -> crate::A { crate::m!(); crate::A }\n")
        (src / "a.rs").write_text(
            "mod inner;\nuse crate::{b::{self, Y as Z}};\npub struct A;\n"
            "fn f<'a>(x: &'a str) -> char { let _ = inner::g(); 'x' }\n"
            "#[cfg(test)]\nmod tests {\n    use super::*;\n}\n"
        )
        (src / "a" / "inner.rs").write_text("pub fn g() { super::super::b::h() }\n")
        (src / "b.rs").write_text(
            "pub struct Y;\npub fn h() {}\n#[macro_export]\nmacro_rules! m { () => {} }\n"
        )
        assert check(root, None, quiet=True) == [], check(root, None, quiet=True)
        # b -> a closes a loop a -> b -> a; inner -> b -> a -> inner closes another through it.
        (src / "b.rs").write_text(
            "pub struct Y;\npub fn h() { let _ = crate::a::A; }\nmacro_rules! m { () => {} }\n"
        )
        found = check(root, None, quiet=True)
        assert len(found) == 1, found
        for name in ("src/a.rs", "src/b.rs", "src/a/inner.rs"):
            assert name in found[0], found
        # The crate root re-exports a's item (its interface, no use) while a uses the root's E:
        # no loop. Once the root's own code uses a's item, it is one.
        (src / "b.rs").write_text("pub struct Y;\npub fn h() {}\n")
        (src / "lib.rs").write_text("mod a;\nmod b;\npub use a::A;\npub struct E;\n")
        (src / "a.rs").write_text("mod inner;\nuse crate::E;\npub struct A;\n")
        assert check(root, None, quiet=True) == [], check(root, None, quiet=True)
        (src / "lib.rs").write_text("mod a;\nmod b;\npub use a::A;\npub struct E;\nfn f() -> A { a::A }\n")
        found = check(root, None, quiet=True)
        assert len(found) == 1 and "src/lib.rs" in found[0], found


def main() -> int:
    self_test()
    root = Path(__file__).resolve().parent.parent
    pkgs = [Path(a).resolve() for a in sys.argv[1:]] or None
    for p in pkgs or []:
        if not (p / "Cargo.toml").is_file() or root not in (p, *p.parents):
            print(f"check_import_loops: {p}: not a package of the workspace {root}")
            return 2
    problems = check(root, pkgs)
    for p in problems:
        print(p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
