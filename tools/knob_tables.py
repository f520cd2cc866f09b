"""Rewrite the search spaces of ``ecp210 tune`` in docs/report.md ("Tuning", between the
``<!-- begin knobs -->`` and ``<!-- end knobs -->`` markers) from the controller registry's
declarations (``Law.knobs``); tests/test_lab_config.py fails when the document is stale.

    python tools/knob_tables.py [docs/report.md]
"""

from __future__ import annotations

import sys
from pathlib import Path

from ecp210.rig.lab.experiment import update_generated
from ecp210.rig.lab.knobs import knob_tables


def main(argv: list[str]) -> int:
    doc = Path(argv[0]) if argv else Path(__file__).parents[1] / "docs" / "report.md"
    update_generated(doc, {"knobs": knob_tables()})
    print(f"updated {doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
