#!/usr/bin/env python3
"""Structure checks run by CI (issue 13), printing each violation with its location:

1. Layering: `crate::sim` (and `relume::sim` inside the crate) is used only in `src/sim`, `src/report`
   and the CLI (`src/main.rs`): the production path never depends on the simulator.
2. Function length: no function in `src/`, `color/src/` or `pipeline/src/` is longer than MAX_LINES
   lines, unless the line right above it (or its doc comment block) contains `long-fn:` with the
   reason.

Exit status 1 when anything is found. Usage: tools/check_structure.py [repo root]
"""
import pathlib
import re
import sys

MAX_LINES = 120
root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else pathlib.Path(__file__).resolve().parent.parent)
bad = []

allowed = ("src/sim/", "src/report/", "src/main.rs")
for p in sorted((root / "src").rglob("*.rs")):
    rel = p.relative_to(root).as_posix()
    if rel.startswith(allowed):
        continue
    for i, line in enumerate(p.read_text().splitlines(), 1):
        code = line.split("//")[0]
        if re.search(r"\bcrate::sim\b|\brelume::sim\b|\bsuper::sim\b", code):
            bad.append(f"{rel}:{i}: uses the simulator outside src/sim, src/report and the CLI: {line.strip()}")

fn_re = re.compile(r"^\s*(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?(extern\s+\"C\"\s+)?fn\s+(\w+)")
for base in ("src", "color/src", "pipeline/src"):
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
print("check_structure: layering and function lengths ok")
