"""Rewrite the search spaces of ``ecp210 tune`` in docs/report.md ("Tuning", between the
``<!-- begin knobs -->`` and ``<!-- end knobs -->`` markers) from the controller registry's
declarations (``Law.knobs``); tests/test_lab_config.py fails when the document is stale."""

from __future__ import annotations

import argparse
from pathlib import Path

from ecp210.rig.lab.experiment import update_generated
from ecp210.rig.lab.knobs import knob_tables


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("doc", nargs="?", default=str(Path(__file__).parents[1] / "docs" / "report.md"),
                   help="the document to rewrite (default: docs/report.md)")
    args = p.parse_args()
    update_generated(args.doc, {"knobs": knob_tables()})
    print(f"updated {args.doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
