"""The live view as a person sees it: the Rerun viewer opened on a replayed profile run under a
virtual display (Xvfb, Mesa's software Vulkan), its own screenshots of each view read back as
pixels (tools/viewer_shots.py)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ecp210.rig.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
VULKAN_ICD = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")

pytestmark = pytest.mark.slow


def coloured(path: Path) -> np.ndarray:
    """Mask of the clearly coloured pixels (plot lines, points; not the grey UI or text)."""
    from PIL import Image

    rgb = np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)
    return (rgb.max(axis=2) - rgb.min(axis=2)) > 60


def test_every_view_shows_data_on_the_default_timeline(tmp_path: Path) -> None:
    if shutil.which("Xvfb") is None or not VULKAN_ICD.is_file():
        pytest.skip("no Xvfb or no Vulkan software renderer (apt-get install xvfb "
                    "mesa-vulkan-drivers; .ci/run installs them)")
    log = tmp_path / "run.mcap"
    assert main(["run", "--reference", "minjerk:0.02@1.5,hold@1.5", "--out", str(log),
                 "-q"]) == 0
    out = tmp_path / "shots"
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "viewer_shots.py"), str(log),
                           "--out", str(out), "--views", "--prefix", "run", "--at", "3"],
                          capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stderr[-2000:]
    shots = {p.name.removeprefix("run-3s-").removesuffix(".png"): p
             for p in out.glob("run-3s-*.png")}
    series = {"position", "tracking", "force", "error", "velocity", "surface", "reaching",
              "uinf", "late", "timing", "clock", "terms"}
    assert series | {"phase-cart1", "phase-cart2", "events"} <= set(shots), sorted(shots)
    for name in series:
        mask = coloured(shots[name])
        cols = np.flatnonzero(mask.any(axis=0))
        # a line across most of the window, not a dot at the playhead
        assert len(cols) and cols[-1] - cols[0] > 0.5 * mask.shape[1], name
    for name in ("phase-cart1", "phase-cart2"):
        ys, xs = np.nonzero(coloured(shots[name]))
        h, w = coloured(shots[name]).shape
        assert len(xs) > 200, name  # a trail of many points
        assert np.ptp(xs) > 0.2 * w and np.ptp(ys) > 0.2 * h, name
    area = {n: np.prod(coloured(p).shape) for n, p in shots.items()}
    assert max(area, key=area.get) == "position", area
