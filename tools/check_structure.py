#!/usr/bin/env python3
"""Structure checks run by CI, printing each violation with its location:

1. Function length: no function in the workspace's crates is longer than MAX_LINES lines, unless
   the line right above it (or its doc comment block) contains `long-fn:` with the reason.
2. Unsafe code: every `unsafe {` block has a `// SAFETY:` comment on one of the SAFETY_LOOKBACK
   lines above it, saying why it is sound.

The layering between crates is Cargo's (each crate's declared dependencies), checked by the
`crate_layering` test from `cargo metadata`, not here.

Exit status 1 when anything is found. Usage: tools/check_structure.py [repo root]
"""
import pathlib
import re
import sys

MAX_LINES = 120
SAFETY_LOOKBACK = 4
CRATES = ("src", "core/src", "sim/src", "color/src", "pipeline/src")
root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else pathlib.Path(__file__).resolve().parent.parent)
bad = []

for base in CRATES:
    for p in sorted((root / base).rglob("*.rs")):
        rel = p.relative_to(root).as_posix()
        lines = p.read_text().splitlines()
        for i, line in enumerate(lines):
            code = line.split("//")[0]
            if re.search(r"\bunsafe\s*\{", code):
                above = lines[max(0, i - SAFETY_LOOKBACK):i] + [line]
                if not any("SAFETY:" in a for a in above):
                    bad.append(f"{rel}:{i + 1}: an unsafe block without a `// SAFETY:` comment above it")

fn_re = re.compile(r"^\s*(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?(extern\s+\"C\"\s+)?fn\s+(\w+)")
for base in CRATES:
    for p in sorted((root / base).rglob("*.rs")):
        rel = p.relative_to(root).as_posix()
        lines = p.read_text().splitlines()
        i = 0
        while i < len(lines):
            m = fn_re.match(lines[i])
            if not m:
                i += 1
                continue
            # Find the opening brace (or a `;` for a declaration), then its matching close.
            depth, start, j, opened = 0, i, i, False
            while j < len(lines):
                code = re.sub(r"'.'|\"(\\.|[^\"\\])*\"", "", lines[j].split("//")[0])
                if not opened and ";" in code and "{" not in code:
                    break
                for ch in code:
                    if ch == "{":
                        depth += 1
                        opened = True
                    elif ch == "}":
                        depth -= 1
                if opened and depth == 0:
                    break
                j += 1
            n = j - start + 1
            if opened and n > MAX_LINES:
                k = start - 1
                reason = False
                while k >= 0 and lines[k].strip().startswith(("///", "//", "#[")):
                    reason |= "long-fn:" in lines[k]
                    k -= 1
                if not reason:
                    bad.append(f"{rel}:{start + 1}: fn {m.group(7)} is {n} lines (> {MAX_LINES}); split it, or say why above it with `// long-fn: …`")
            i = start + 1

for b in bad:
    print(b)
if bad:
    print(f"check_structure: {len(bad)} problem(s)")
    sys.exit(1)
print("check_structure: function lengths and SAFETY comments ok")
