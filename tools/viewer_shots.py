"""Screenshots of the Rerun live view, taken by the viewer itself under a virtual display.

    python tools/viewer_shots.py RUN.mcap|RUN.rrd --out DIR [--at S ...] [--views]
    python tools/viewer_shots.py --live "--reference 0.02@20 --duration 20" --out DIR --at 5 --at 15

A log is replayed to a ``.rrd`` with ``ecp210 replay --save`` and opened in a spawned viewer
(``rr.Viewer.spawn``); at each time ``--at`` (s on the ``time`` timeline, default the end) the
tool sets the playhead and saves the viewer's own screenshot (``save_screenshot``), of the
whole window and, with ``--views``, of each view. ``--live ARGS`` runs ``ecp210 run --realtime
--rerun-connect`` with those arguments into the viewer instead and takes the screenshots at
those seconds of the run (as far as the viewer has received it), the viewer following.

Without a display the tool starts ``Xvfb`` on a free display number; the viewer renders with
Mesa's software Vulkan (``apt-get install xvfb mesa-vulkan-drivers``). The viewer's INFO logs
are silenced (``RUST_LOG=warn``). Prints one line per file written; exit 2 on bad arguments,
1 when the viewer gives no screenshot.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

TIMELINE = "time"
"""The timeline the live view opens on (ecp210.rig.telemetry.blueprint)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def display() -> Iterator[None]:
    """A display for the viewer: the one set, else an Xvfb of our own (stopped at the end)."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        yield
        return
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise SystemExit("viewer_shots: no display and no Xvfb (apt-get install xvfb)")
    num = next(n for n in range(90, 200) if not Path(f"/tmp/.X11-unix/X{n}").exists()
               and not Path(f"/tmp/.X{n}-lock").exists())
    proc = subprocess.Popen([xvfb, f":{num}", "-screen", "0", "2560x1600x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.environ["DISPLAY"] = f":{num}"
    try:
        deadline = time.monotonic() + 30
        while not Path(f"/tmp/.X11-unix/X{num}").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        yield
    finally:
        del os.environ["DISPLAY"]
        proc.terminate()
        proc.wait(timeout=30)


def retry(what: str, call: Any, timeout: float) -> Any:
    """``call()`` until it stops raising (the viewer is loading or rendering slowly)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return call()
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            if time.monotonic() > deadline:
                why = f"viewer_shots: {what}: no answer in {timeout:g} s ({exc})"
                raise SystemExit(why) from None
            time.sleep(0.5)


def shoot(viewer: Any, out: Path, stem: str, views: bool, timeout: float,
          settle: float = 5.0) -> list[Path]:
    """The whole window and, with ``views``, each view, as PNGs named after ``stem``, after
    ``settle`` s for the frame at a new time to render."""
    time.sleep(settle)
    files = [out / f"{stem}.png"]
    retry("screenshot", lambda: viewer.save_screenshot(str(files[0])), timeout)
    if views:
        for v in viewer.get_state().views:
            path = out / f"{stem}-{v.origin.strip('/').replace('/', '-') or 'root'}.png"
            retry(f"screenshot of {v.name}", lambda v=v, p=path:
                  viewer.save_screenshot(str(p), view_id=v.view_id), timeout)
            files.append(path)
    return files


def spawn(size: str, rrd: Path | None, port: int) -> Any:
    import rerun as rr

    extra = [str(rrd)] if rrd else []
    return rr.Viewer.spawn(port=port, hide_welcome_screen=True,
                           extra_args=[*extra, "--window-size", size])


def loaded(viewer: Any, timeout: float) -> None:
    """Wait until the viewer has the recording and is loading nothing more."""

    def done() -> None:
        state = viewer.get_state()
        if state.loading or not state.recordings or not state.recordings[0].timelines:
            raise RuntimeError("still loading")

    retry("load", done, timeout)


def replayed(args: argparse.Namespace, tmp: Path) -> list[Path]:
    path = Path(args.log)
    if path.suffix == ".mcap":
        rrd = tmp / f"{path.stem}.rrd"
        subprocess.run([sys.executable, "-m", "ecp210", "replay", str(path), "--save", str(rrd)],
                       check=True, stdout=subprocess.DEVNULL)
    else:
        rrd = path
    viewer = spawn(args.size, rrd, free_port())
    files = []
    try:
        loaded(viewer, args.timeout)
        for t in args.at or [None]:
            if t is None:
                rec = viewer.get_state().recordings[0]
                t = next(tl.end for tl in rec.timelines if tl.name == TIMELINE) / 1e9
            retry("set time", lambda t=t: viewer.set_time(TIMELINE, duration=t,
                                                          play_state="paused"), args.timeout)
            files += shoot(viewer, args.out, f"{args.prefix or path.stem}-{t:g}s", args.views,
                           args.timeout)
    finally:
        viewer.quit()
    return files


def run_time(viewer: Any) -> float:
    """Seconds of the run the viewer has received so far (0 before its recording arrives)."""
    with contextlib.suppress(ConnectionError, TimeoutError):
        for rec in viewer.get_state().recordings:
            for tl in rec.timelines:
                if tl.name == TIMELINE:
                    return float(tl.end) / 1e9
    return 0.0


def live(args: argparse.Namespace, tmp: Path) -> list[Path]:
    """Screenshots of a live run; its MCAP log goes to ``tmp`` unless ``--live`` names one. A
    run that ends before the viewer has received ``t`` s of it is an error, not a picture of an
    empty viewer."""
    port = free_port()
    viewer = spawn(args.size, None, port)
    words = shlex.split(args.live)
    out = [] if "--out" in words else ["--out", str(tmp / "live.mcap")]
    cmd = [sys.executable, "-m", "ecp210", "run", "--realtime", "-q", "--rerun-connect",
           f"rerun+http://127.0.0.1:{port}/proxy", *out, *words]
    files: list[Path] = []
    run = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    try:
        for t in sorted(args.at or [5.0]):
            # the screenshot at t s of the run as the viewer received it, the viewer following
            while run_time(viewer) < t and run.poll() is None:
                time.sleep(0.05)
            if run_time(viewer) < t:
                raise SystemExit(f"viewer_shots: the live run ended (exit {run.returncode}) "
                                 f"before the viewer had {t:g} s of it")
            with contextlib.suppress(ConnectionError, TimeoutError):  # it follows by default
                viewer.set_time(play_state="following")
            files += shoot(viewer, args.out, f"{args.prefix or 'live'}-{t:g}s", args.views,
                           args.timeout, settle=0.0)
        if run.wait(timeout=600):
            raise SystemExit(f"viewer_shots: the live run failed (exit {run.returncode})")
    finally:
        if run.poll() is None:
            run.terminate()
            run.wait(timeout=60)
        viewer.quit()
    return files


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("log", nargs="?", help="an ecp210 MCAP log or a .rrd file")
    src.add_argument("--live", metavar="ARGS", help="arguments of a live `ecp210 run`")
    p.add_argument("--out", type=Path, required=True, help="directory for the PNG files")
    p.add_argument("--at", type=float, action="append", help="time (s) of a screenshot")
    p.add_argument("--views", action="store_true", help="also one screenshot per view")
    p.add_argument("--size", default="1600x1000", help="viewer window size (points)")
    p.add_argument("--prefix", default="", help="file name prefix (default: the log's name)")
    p.add_argument("--timeout", type=float, default=180.0, help="s to wait for the viewer")
    args = p.parse_args(argv)
    if args.log and not Path(args.log).is_file():
        p.error(f"{args.log}: no such file")
    if any(t < 0 for t in args.at or []):
        p.error("--at: times must be >= 0 s")
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("RUST_LOG", "warn")
    os.environ.setdefault("WINIT_X11_SCALE_FACTOR", "1")  # software rendering: 1 px per point
    with tempfile.TemporaryDirectory() as tmp, display():
        os.environ.setdefault("XDG_RUNTIME_DIR", tmp)
        files = live(args, Path(tmp)) if args.live else replayed(args, Path(tmp))
    for f in files:
        print(f)
    return 0 if files and all(f.is_file() for f in files) else 1


if __name__ == "__main__":
    sys.exit(main())
