#!/usr/bin/env python3
"""Compares two output directories of relume runs file by file (tools/compare_runs.sh).

Non-EXR files must be byte-identical. EXR files must have the same header attributes (name, type
and value bytes) and byte-identical data after the header (offset table and pixel chunks). The
attribute *order* is not compared: the `exr` crate keeps custom attributes in a std HashMap and
writes them in its per-process random order, so two runs of the same binary differ there
(a known upstream behaviour, noted in the issue).

Usage: same_output.py DIR_A DIR_B   (exit 1 and a line per difference)
"""
import pathlib
import sys


def exr_split(b):
    """(attributes dict, rest bytes) of a single-part scanline/tiled EXR."""
    assert b[:4] == b"\x76\x2f\x31\x01", "not an EXR"
    i, attrs = 8, {}
    while b[i] != 0:
        n = b.index(b"\0", i)
        name = b[i:n]
        t = b.index(b"\0", n + 1)
        typ = b[n + 1:t]
        size = int.from_bytes(b[t + 1:t + 5], "little")
        attrs[name] = (typ, b[t + 5:t + 5 + size])
        i = t + 5 + size
    return attrs, b[i + 1:]


a, b = map(pathlib.Path, sys.argv[1:3])
names = sorted(p.name for p in a.iterdir())
bad = []
if names != sorted(p.name for p in b.iterdir()):
    bad.append("different file lists")
for n in names:
    x, y = (a / n).read_bytes(), (b / n).read_bytes()
    if n.endswith(".exr"):
        if exr_split(x) != exr_split(y):
            bad.append(f"{n}: header attributes or pixel data differ")
    elif x != y:
        bad.append(f"{n}: bytes differ")
for m in bad:
    print(m)
sys.exit(1 if bad else 0)
