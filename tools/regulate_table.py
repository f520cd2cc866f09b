"""Regulation from anywhere (issue 21, docs/report.md): every law of ``ecp210 experiment
compare`` (and the paper's gains) from x2(0) in {−30, 0, +35} mm, cart 1 at rest against cart 2
on the side that must go round the backlash gap, to x2d = 20 mm, and through profiles that step
down to 10 mm at 45 ms, 300 ms and 3 s; with ``[controller] geometry = "state"`` and "plan".

Each cell: the time (s) from the last change of the setpoint to the last entry into ±0.5 mm
(— = not in the band at the end) and the final |x2 − x2d| (mm).

    python tools/regulate_table.py [--docs docs/report.md]
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

import ecp210

BAND = 0.5e-3
C = 0.01
LAWS = (("smc-hinf (paper)", "paper", "smc-hinf"), ("robust", "robust", "smc-hinf"),
        ("tuned", "tuned", "smc-hinf"), ("pi", "paper", "pi"), ("pd1", "paper", "pd1"),
        ("pid1", "paper", "pid1"), ("pd2", "paper", "pd2"), ("place", "paper", "place"),
        ("lqr", "paper", "lqr"))
CASES = (("x2(0) = −30 mm", -0.03, "", 0.0), ("x2(0) = 0", 0.0, "", 0.0),
         ("x2(0) = +35 mm", 0.035, "", 0.0),
         ("down at 45 ms", 0.0, "0.02@0.045, 0.01@6", 0.045),
         ("down at 300 ms", 0.0, "0.02@0.3, 0.01@6", 0.3),
         ("down at 3 s", 0.0, "0.02@3, 0.01@5", 3.0))


def cell(name: str, kind: str, geometry: str, x20: float, profile: str, at: float) -> str:
    over: dict[str, Any] = {"controller": {"type": kind, "x2d": 0.02, "geometry": geometry}}
    if x20:
        side = 1.0 if x20 > 0.02 else -1.0
        over["plant"] = {"x2_0": x20, "x1_0": x20 + side * C / 2}
    if profile:
        over["reference"] = {"profile": profile}
    cfg = ecp210.load_config(name).with_overrides(**over)
    r = ecp210.run(cfg, out="", duration=at + 6.0, handle_signals=False)
    f = list(r.fields)
    t, e = r.data[:, f.index("t")], np.abs(r.data[:, f.index("x2")] - r.data[:, f.index("x2d")])
    out = np.nonzero(e > BAND)[0]
    settle = "—" if e[-1] > BAND else f"{(t[out[-1] + 1] if len(out) else 0.0) - at:.2f}"
    return f"{settle} / {1e3 * e[-1]:.2f}"


def table() -> str:
    head = "| law | geometry | " + " | ".join(c[0] for c in CASES) + " |"
    rows = [head, "|---|---|" + "---:|" * len(CASES)]
    for label, name, kind in LAWS:
        for geometry in ("state", "plan"):
            cells = [cell(name, kind, geometry, x20, prof, at) for _, x20, prof, at in CASES]
            rows.append(f"| {label} | {geometry} | " + " | ".join(cells) + " |")
            print(rows[-1], file=sys.stderr, flush=True)
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--docs", type=Path, help="rewrite the regulate-table block of this file")
    args = ap.parse_args()
    text = table()
    if args.docs:
        doc = args.docs.read_text(encoding="utf-8")
        block = f"<!-- begin regulate-table -->\n{text}\n<!-- end regulate-table -->"
        new, n = re.subn(r"<!-- begin regulate-table -->.*?<!-- end regulate-table -->",
                         lambda _: block, doc, flags=re.S)
        if not n:
            raise SystemExit(f"{args.docs}: no regulate-table block")
        args.docs.write_text(new, encoding="utf-8")
    else:
        print(text)


if __name__ == "__main__":
    main()
