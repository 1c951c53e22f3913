#!/usr/bin/env python3
"""Lists Rust functions by length (lines from `fn` to its closing brace).

    python3 tools/fn_lengths.py [--over N] [PATH ...]   (default: src, N 0)

Prints `lines  file:line  Type::name`, longest first; exits 1 when any
function is longer than N lines and N was given (so it can gate a check).
A small tokenizer skips comments, strings (raw ones too) and char literals,
so braces inside them do not count; nested fns are listed on their own and
also count in the function around them.
"""

import argparse
import os
import re
import sys

IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def tokens(src):
    """Yields (kind, text, line) for identifiers and the punctuation that
    matters here: { } ( ) < > ; and `for`-style keywords as identifiers."""
    i, line, n = 0, 1, len(src)
    while i < n:
        c = src[i]
        if c == "\n":
            line += 1
            i += 1
        elif c.isspace():
            i += 1
        elif src.startswith("//", i):
            j = src.find("\n", i)
            i = n if j < 0 else j
        elif src.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if src.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif src.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    line += src[i] == "\n"
                    i += 1
        elif re.match(r"b?r#*\"", src[i:i + 260]):
            m = re.match(r"b?r(#*)\"", src[i:])
            end = '"' + m.group(1)
            j = src.find(end, i + m.end())
            j = n if j < 0 else j + len(end)
            line += src.count("\n", i, j)
            i = j
        elif c == '"' or src.startswith('b"', i):
            i += 1 if c == '"' else 2
            while i < n and src[i] != '"':
                if src[i] == "\\":
                    i += 1
                line += src[i] == "\n"
                i += 1
            i += 1
        elif c == "'":
            # A char literal ('a', '\n', '\u{1F600}') or a lifetime ('a).
            m = re.match(r"'(\\.[^']*|[^\\'])'", src[i:])
            i += m.end() if m else 1
        elif c.isalpha() or c == "_":
            m = IDENT.match(src, i)
            yield ("id", m.group(0), line)
            i = m.end()
        else:
            if c in "{}();<>":
                yield ("p", c, line)
            i += 1


def impl_name(words):
    """`impl<T> Trait for Foo<T>` -> `Foo`; `impl Foo` -> `Foo`."""
    if "for" in words:
        words = words[words.index("for") + 1:]
    depth, names = 0, []
    for w in words:
        if w == "<":
            depth += 1
        elif w == ">":
            depth = max(0, depth - 1)
        elif depth == 0 and IDENT.fullmatch(w) and w not in ("impl", "dyn", "unsafe", "const", "where"):
            names.append(w)
            if "where" in words:
                break
    return names[-1] if names else "?"


def functions(path):
    with open(path, encoding="utf-8") as f:
        toks = list(tokens(f.read()))
    out = []
    # Stack of open braces: ("impl", name) / ("fn", name, line) / ("block",).
    stack = []
    pending = None  # what the next `{` opens
    i = 0
    while i < len(toks):
        kind, text, line = toks[i]
        if kind == "id" and text == "impl" and pending is None:
            j, words = i + 1, []
            while j < len(toks) and toks[j][1] not in ("{", ";"):
                words.append(toks[j][1])
                j += 1
            pending = ("impl", impl_name(words))
        elif kind == "id" and text == "fn" and i + 1 < len(toks) and toks[i + 1][0] == "id":
            owner = next((s[1] for s in reversed(stack) if s[0] in ("impl", "fn")), None)
            name = toks[i + 1][1]
            pending = ("fn", f"{owner}::{name}" if owner else name, line)
            # Skip the signature's parentheses so a `{` in a default or a
            # closure type cannot be taken for the body.
            j, depth = i + 2, 0
            while j < len(toks):
                t = toks[j][1]
                if t == "(":
                    depth += 1
                elif t == ")":
                    depth -= 1
                elif depth == 0 and t in ("{", ";"):
                    break
                j += 1
            i = j
            continue
        elif kind == "p" and text == ";" and pending is not None and pending[0] == "fn":
            pending = None  # a declaration without a body (trait method)
        elif kind == "p" and text == "{":
            stack.append(pending or ("block",))
            pending = None
        elif kind == "p" and text == "}":
            if stack:
                top = stack.pop()
                if top[0] == "fn":
                    out.append((line - top[2] + 1, f"{path}:{top[2]}", top[1]))
        i += 1
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="*", default=["src"])
    ap.add_argument("--over", type=int, default=None, help="list only longer fns; exit 1 if any")
    ap.add_argument("--top", type=int, default=None, help="list only the N longest")
    args = ap.parse_args()
    files = []
    for p in args.paths:
        if os.path.isdir(p):
            for root, _, names in os.walk(p):
                files += [os.path.join(root, f) for f in sorted(names) if f.endswith(".rs")]
        else:
            files.append(p)
    fns = []
    for f in sorted(files):
        fns += functions(f)
    fns.sort(key=lambda x: (-x[0], x[1]))
    if args.over is not None:
        fns = [f for f in fns if f[0] > args.over]
    if args.top is not None:
        fns = fns[: args.top]
    for n, where, name in fns:
        print(f"{n:5}  {where}  {name}")
    return 1 if args.over is not None and fns else 0


if __name__ == "__main__":
    sys.exit(main())
