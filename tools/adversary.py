"""Replay the adversary set of issue 23 against ``ecp210 run``, its configuration and its logs.

    python tools/adversary.py [--budget 1200] [--fuzz 60] [-v]

Every case is a function taking a scratch folder and returning None when it held, else
``"traceback: ..."`` (an exception reached the user), ``"silent: ..."`` (bad input accepted,
a failure with exit 0, or a refusal that names nothing) or ``"lost: ..."`` (a log or its stop
event lost, a damaged log read as complete). The set:

- **config**: every bad input of the issue (non-UTF-8 and deep TOML, out-of-range keys, NUL
  bytes, reference CSVs that are devices, FIFOs, folders or too big, driver URLs, options below
  a double's resolution), refused with exit 2 and one line naming the key;
- **fuzz**: extreme values (±1e308, 1e-308, 0, -1, 2**63, NaN, strings, lists) in every key of
  the configuration, through ``ecp210 run`` in-process for two ticks: no traceback, and a
  non-zero exit always has its line;
- **signals**: SIGHUP, SIGQUIT, SIGTERM and two SIGINTs mid-run, and stop signals during the
  start-up, against ``python -m ecp210 run``: exit 128 + N, 0 N, a complete log with its stop
  event (or no log at all when the loop never started);
- **sinks**: a Rerun recording onto ``/dev/full``, into a folder, a missing folder, a junk
  server address: a non-zero exit;
- **logs**: every bit of the last chunk's opcode flipped, a byte of each chunk changed, the
  file cut at many points: never read as complete with fewer messages;
- **socket**: the cases of ``tools/adversary_socket.py`` when that module exists (its
  ``cases()`` follows the same protocol).

Prints one line per case that did not hold, then ``cases N / tracebacks N / silent N / lost
N``; exits 1 when any count but ``cases`` is non-zero. Loopback only; every child process has a
timeout and the whole set a time budget (cases past it are reported as skipped, which also
fails the run).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import os
import random
import resource
import signal
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

Case = tuple[str, Callable[[Path], str | None]]

PATIENT = {"driver": {"watchdog": 0.5}, "loop": {"max_missed": 1000},
           "safety": {"stale_ticks": 1000}}
"""The limits of a shared machine (docs/live.md, "Limits")."""

CHILD_TIMEOUT = 300.0
"""Seconds a child ``ecp210 run`` may take (a loaded 2-CPU machine starts one in ~40 s)."""


# -- in-process CLI ----------------------------------------------------------------------------

def run_cli(argv: list[str]) -> tuple[int | None, str, str]:
    """``ecp210 ARGV`` in this process: (exit code, stderr, traceback or "")."""
    from ecp210.rig.cli.main import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code: int | None = main(argv)
        except SystemExit as exc:  # argparse's refusal of an option
            code = int(exc.code or 0) if not isinstance(exc.code, str) else 2
        except BaseException as exc:  # what would reach the user
            return None, err.getvalue(), f"{type(exc).__name__}: {exc}".splitlines()[0]
    return code, err.getvalue(), ""


def refusal(argv: list[str], named: str, *, forbid: str = "") -> Callable[[Path], str | None]:
    """A case: ``ecp210 run ARGV`` must exit 2 with a last line naming ``named`` (and never
    printing ``forbid``)."""

    def case(scratch: Path) -> str | None:
        code, err, tb = run_cli(["run", "--out", "", "-q", *argv])
        last = (err.strip().splitlines() or [""])[-1]
        if tb or "Traceback" in err:
            return f"traceback: {tb or last}"
        if code != 2:
            return f"silent: exit {code}, expected 2 ({last or 'no message'})"
        if named not in last:
            return f"silent: the refusal does not name {named!r}: {last}"
        if forbid and forbid in err:
            return f"silent: the refusal prints {forbid!r}"
        return None

    return case


def toml_case(text: str | bytes, named: str) -> Callable[[Path], str | None]:
    """A case: a configuration file of ``text`` refused naming ``named``."""

    def case(scratch: Path) -> str | None:
        path = scratch / "bad.toml"
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text, encoding="utf-8")
        return refusal(["--config", str(path)], named)(scratch)

    return case


def csv_case(kind: str) -> Callable[[Path], str | None]:
    """A case: ``--reference csv:PATH`` with PATH a device, a FIFO, a folder or too big -- in
    a child process with its address space capped at 4 GB and a timeout, so that a regression
    (reading /dev/zero to the end, waiting on the FIFO) fails the case, not the machine."""

    def case(scratch: Path) -> str | None:
        path = {"zero": Path("/dev/zero"), "fifo": scratch / "pipe", "folder": scratch,
                "big": scratch / "big.csv"}[kind]
        if kind == "fifo":
            os.mkfifo(path)
        elif kind == "big":
            with open(path, "wb") as f:
                f.truncate(1 << 30)
        want = "too big" if kind == "big" else "not a regular file"

        def cap() -> None:
            resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))

        try:
            run = subprocess.run([sys.executable, "-m", "ecp210", "run", "--out", "", "-q",
                                  "--reference", f"csv:{path}"], capture_output=True,
                                 text=True, timeout=CHILD_TIMEOUT, preexec_fn=cap)
        except subprocess.TimeoutExpired:
            return f"silent: csv:{path} still not refused after {CHILD_TIMEOUT:g} s"
        last = (run.stderr.strip().splitlines() or [""])[-1]
        if "Traceback" in run.stderr:
            return f"traceback: {last}"
        if run.returncode != 2 or want not in last:
            return f"silent: exit {run.returncode}: {last}"
        return None

    return case


def config_cases() -> list[Case]:
    """The bad inputs of issue 23 (items 7-9) and the earlier campaign's kinds."""
    toml = [
        ("non-UTF-8 config", b"[controller]\nx2d = 0.01 # \xff\xfe\n", "not UTF-8"),
        ("5000-deep TOML array", "a = " + "[" * 5000 + "]" * 5000, "nested too deep"),
        ("invalid TOML", "[controller\n", "not valid TOML"),
        ("[controller] p = 0.001", "[controller]\np = 0.001\n", "p = 0.001"),
        ("[log] queue = 2**40", "[log]\nqueue = 1099511627776\n", "queue"),
        ("NUL in [log] out", '[log]\nout = "a\\u0000b"\n', "out = "),
        ("plant.x1_0 = 1e308", "[plant]\nx1_0 = 1e308\n", "x1_0"),
        ("encoder.noise = 1e308", "[plant.encoder]\nnoise = 1e308\n", "noise"),
        ("plant.m1 = 1e-308", "[plant]\nm1 = 1e-308\n", "m1"),
        ("observer_poles all 0", "[controller]\nobserver_poles = [0.0, 0.0, 0.0, 0.0]\n",
         "observer_poles"),
        ("place_poles all 0", "[controller]\nplace_poles = [0.0, 0.0, 0.0, 0.0, 0.0]\n",
         "place_poles"),
        ("[loop] duration = nan", "[loop]\nduration = nan\n", "duration"),
        ("[controller] beta = inf", "[controller]\nbeta = inf\n", "beta"),
        ("unknown key", "[loop]\nrat = 1\n", "rat"),
    ]
    cases: list[Case] = [(f"config: {name}", toml_case(text, named))
                         for name, text, named in toml]
    options = [
        ("--duration 1e308", ["--duration", "1e308"], "duration"),
        ("--duration 1e-9", ["--duration", "1e-9"], "at least one period"),
        ("--x2d 1e-1000", ["--x2d", "1e-1000"], "below the resolution"),
        ("--x2d 1e400", ["--x2d", "1e400"], "finite"),
        ("sine:0.003/1e308@10", ["--reference", "sine:0.003/1e308@10"], "frequencies"),
        ("--repeat 0", ["--repeat", "0"], "repeat"),
        ("serial://socket://127.0.0.1:99999", ["--driver", "serial://socket://127.0.0.1:99999"],
         "1..65535"),
        ("unknown driver scheme", ["--driver", "nope://x"], "nope"),
        ("--config folder", ["--config", "/tmp"], "/tmp"),
        ("--config /dev/zero", ["--config", "/dev/zero"], "/dev/zero"),
        ("--rerun-save into a folder", ["--rerun-save", "/tmp"], "rerun_addr"),
        ("--rerun-save into a missing folder", ["--rerun-save", "/nonexistent/x.rrd"],
         "rerun_addr"),
        ("--rerun-connect junk", ["--rerun-connect", "junk"], "rerun_addr"),
    ]
    cases += [(f"option: {name}", refusal(argv, named)) for name, argv, named in options]
    cases.append(("option: can://?config=/etc/passwd",
                  refusal(["--driver", "can://?config=/etc/passwd"], "config=",
                          forbid="root:")))
    cases += [(f"csv: {kind}", csv_case(kind)) for kind in ("zero", "fifo", "folder", "big")]
    cases.append(("config: stale socket that cannot be removed", stale_socket))
    cases.append(("live: controller.p = 0.001", live_p))
    return cases


def stale_socket(scratch: Path) -> str | None:
    """A socket file nobody listens on, in a folder this user cannot write (root: a folder
    made immutable is not available everywhere, so the unlink is refused as for any user)."""
    import socket

    from ecp210.errors import ConfigError
    from ecp210.rig.remote.server import ControlServer

    path = scratch / "c.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()
    real = os.unlink

    def refuse(p: Any, *a: Any, **k: Any) -> None:
        if str(p) == str(path):
            raise PermissionError(13, "Permission denied", str(p))
        real(p, *a, **k)

    os.unlink = refuse  # type: ignore[assignment]
    try:
        ControlServer(str(path)).close()
    except ConfigError as exc:
        return None if "cannot be removed" in str(exc) else f"silent: {exc}"
    except Exception as exc:
        return f"traceback: {type(exc).__name__}: {exc}"
    finally:
        os.unlink = real  # type: ignore[assignment]
    return "silent: a stale socket that cannot be removed was accepted"


def live_p(scratch: Path) -> str | None:
    """A live ``set controller.p = 0.001`` is validated like the file (ChangeRejected)."""
    import ecp210
    from ecp210.errors import ChangeRejected
    from ecp210.rig.remote.change import prepare_change

    try:
        prepare_change(ecp210.load_config("paper"), None, {"controller.p": 0.001}, 1)
    except ChangeRejected as exc:
        return None if "p = 0.001" in str(exc) else f"silent: {exc}"
    except Exception as exc:
        return f"traceback: {type(exc).__name__}: {exc}"
    return "silent: controller.p = 0.001 accepted live"


# -- config fuzz -------------------------------------------------------------------------------

FUZZ_VALUES: tuple[Any, ...] = (1e308, -1e308, 1e-308, 0, -1, 2**63, float("nan"), "x", [],
                                [1e308] * 5, True)


def leaves(obj: Any, prefix: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """(path, default) of every key of a configuration (nested tables walked)."""
    from ecp210.settings import Settings

    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, Settings):
            yield from leaves(v, (*prefix, f.name))
        else:
            yield (*prefix, f.name), v


def fuzz_case(path: tuple[str, ...], value: Any) -> Callable[[Path], str | None]:
    def case(scratch: Path) -> str | None:
        from ecp210.rig.config import dump_config, load_config

        data = load_config("paper").with_overrides(**PATIENT).to_dict()
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        cfg = scratch / "fuzz.toml"
        cfg.write_text(dump_config(data), encoding="utf-8")
        code, err, tb = run_cli(["run", "--config", str(cfg), "--duration", "0.002", "--out",
                                 "", "--lockstep", "--driver", "sim://", "-q"])
        last = (err.strip().splitlines() or [""])[-1]
        if tb or "Traceback" in err:
            return f"traceback: {tb or last}"
        if code not in (0, 1, 2):
            return f"silent: exit {code}"
        if code and not last:
            return f"silent: exit {code} without a message"
        return None

    return case


def fuzz_cases(n: int, seed: int = 23) -> list[Case]:
    """``n`` (key, extreme value) pairs, drawn with ``seed`` (0: all of them)."""
    from ecp210.rig.config import Config

    pairs = [(p, v) for p, _ in leaves(Config()) for v in FUZZ_VALUES
             if p[0] != "log" or p[-1] not in ("out", "rerun", "rerun_addr")]
    if n:
        pairs = random.Random(seed).sample(pairs, min(n, len(pairs)))
    return [(f"fuzz: {'.'.join(p)} = {v!r}"[:90], fuzz_case(p, v)) for p, v in pairs]


# -- signals and sinks (child processes) -------------------------------------------------------

def child(scratch: Path, *args: str) -> subprocess.Popen[str]:
    from ecp210.rig.config import dump_config, load_config

    cfg = scratch / "patient.toml"
    cfg.write_text(dump_config(load_config("paper").with_overrides(**PATIENT)))
    return subprocess.Popen([sys.executable, "-m", "ecp210", "run", "--config", str(cfg),
                             *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def finish(proc: subprocess.Popen[str]) -> tuple[int | None, str]:
    try:
        _, err = proc.communicate(timeout=CHILD_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        return None, err
    return proc.returncode, err


def catches(pid: int, signum: int) -> bool:
    """The process has a handler of its own for ``signum`` (/proc: SigCgt)."""
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


def check_stopped(code: int | None, err: str, out: Path, signum: int) -> str | None:
    """Exit 128 + N, no traceback, and a complete log with its stop event -- or, when the
    loop never started, the one start-up line and no log."""
    import ecp210
    from ecp210.errors import ConfigError

    name = signal.Signals(signum).name
    if "Traceback" in err:
        return f"traceback: {err.strip().splitlines()[-1]}"
    if code is None:
        return f"silent: no exit in {CHILD_TIMEOUT:g} s after {name}"
    if code != 128 + signum:
        return f"silent: exit {code} after {name}, expected {128 + signum}"
    if "during start-up" in err:
        return f"lost: a half-written log {out} left behind" if out.exists() else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            log = ecp210.read_log(out)
    except ConfigError as exc:
        return f"lost: the log: {exc}"
    if log.truncated or log.damaged:
        return f"lost: the log is {'truncated' if log.truncated else 'damaged'}"
    if not any(e.kind == "stop" and e.text.startswith(f"{name.lower()} ") for e in log.events):
        return f"lost: no stop event for {name}"
    return None


def mid_run(signum: int, twice: bool = False) -> Callable[[Path], str | None]:
    def case(scratch: Path) -> str | None:
        out = scratch / "run.mcap"
        proc = child(scratch, "--duration", "3600", "--out", str(out))
        assert proc.stderr is not None
        line = proc.stderr.readline()
        if not line.startswith("start: "):
            code, err = finish(proc)
            return f"silent: no start line (exit {code}): {(line + err).strip()[-200:]}"
        time.sleep(random.uniform(0.0, 0.5))
        proc.send_signal(signum)
        if twice:
            time.sleep(0.005)
            proc.send_signal(signum)
        code, err = finish(proc)
        return check_stopped(code, err, out, signum)

    return case


def at_start_up(signum: int, delay: float) -> Callable[[Path], str | None]:
    def case(scratch: Path) -> str | None:
        out = scratch / "run.mcap"
        proc = child(scratch, "--duration", "3600", "--out", str(out))
        deadline = time.monotonic() + CHILD_TIMEOUT
        while not catches(proc.pid, signal.SIGHUP) and proc.poll() is None:
            if time.monotonic() > deadline:
                break
            time.sleep(0.001)
        time.sleep(delay)
        proc.send_signal(signum)
        code, err = finish(proc)
        return check_stopped(code, err, out, signum)

    return case


def full_disk(scratch: Path) -> str | None:
    proc = child(scratch, "--duration", "0.5", "--out", "", "--rerun-save", "/dev/full")
    code, err = finish(proc)
    if "Traceback" in err:
        return f"traceback: {err.strip().splitlines()[-1]}"
    return None if code not in (0, None) else f"silent: exit {code} with a .rrd onto /dev/full"


def process_cases() -> list[Case]:
    cases: list[Case] = [
        (f"signal: {signal.Signals(s).name} mid-run", mid_run(s))
        for s in (signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM, signal.SIGINT)]
    cases.append(("signal: two SIGINTs mid-run", mid_run(signal.SIGINT, twice=True)))
    cases += [(f"signal: {signal.Signals(s).name} {d:g} s into the start-up",
               at_start_up(s, d))
              for s, d in ((signal.SIGHUP, 0.0), (signal.SIGTERM, 0.5), (signal.SIGINT, 1.5),
                           (signal.SIGQUIT, 3.0))]
    cases.append(("sink: --rerun-save /dev/full", full_disk))
    return cases


# -- damaged logs ------------------------------------------------------------------------------

def reference_log(scratch: Path) -> tuple[Path, int, int]:
    """A short lockstep log (made once per scratch root): path, ticks, events."""
    import ecp210

    path = scratch.parent / "reference.mcap"
    if not path.exists():
        ecp210.run(ecp210.load_config("paper"), out=path, duration=2.0, handle_signals=False)
    log = ecp210.read_log(path)
    return path, len(log), len(log.events)


def read_damaged(data: bytes, scratch: Path, ticks: int, events: int) -> str | None:
    """Read a damaged copy: never an exception other than ConfigError, never "complete" with
    fewer messages than the original."""
    import ecp210
    from ecp210.errors import ConfigError

    path = scratch / "damaged.mcap"
    path.write_bytes(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            log = ecp210.read_log(path)
    except ConfigError:
        return None
    except Exception as exc:
        return f"traceback: {type(exc).__name__}: {exc}"
    if not (log.truncated or log.damaged) and (len(log) != ticks or len(log.events) != events):
        return (f"lost: read as complete with {len(log)} of {ticks} ticks, "
                f"{len(log.events)} of {events} events")
    return None


def chunk_offsets(path: Path) -> list[int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [c.chunk_start_offset for c in summary.chunk_indexes]


def log_cases() -> list[Case]:
    def flip(which: str, bit: int) -> Callable[[Path], str | None]:
        def case(scratch: Path) -> str | None:
            path, ticks, events = reference_log(scratch)
            data = bytearray(path.read_bytes())
            offsets = chunk_offsets(path)
            at = offsets[-1] if which == "last opcode" else offsets[bit % len(offsets)] + 60
            data[at] ^= 1 << (bit % 8)
            return read_damaged(bytes(data), scratch, ticks, events)

        return case

    def cut(fraction: float) -> Callable[[Path], str | None]:
        def case(scratch: Path) -> str | None:
            path, ticks, events = reference_log(scratch)
            data = path.read_bytes()
            return read_damaged(data[:int(len(data) * fraction)], scratch, ticks, events)

        return case

    cases: list[Case] = [(f"log: last chunk's opcode, bit {b} flipped", flip("last opcode", b))
                         for b in range(8)]
    cases += [(f"log: chunk {b}, a byte of its data flipped", flip("data", b))
              for b in range(8)]
    cases += [(f"log: cut at {f:.1%}", cut(f)) for f in (0.0, 0.01, 0.1, 0.5, 0.9, 0.99, 0.999)]
    return cases


# -- socket cases of the security work -------------------------------------------------------

def socket_cases() -> list[Case]:
    import adversary_socket  # tools/ is on the path of a script in it

    return [(f"socket: {name}", fn) for name, fn in adversary_socket.cases()]


# -- the replay --------------------------------------------------------------------------------

def replay(cases: list[Case], budget: float, verbose: bool) -> dict[str, int]:
    counts = {"cases": 0, "tracebacks": 0, "silent": 0, "lost": 0, "skipped": 0}
    end = time.monotonic() + budget
    with tempfile.TemporaryDirectory(prefix="ecp210-adversary-") as root:
        for i, (name, fn) in enumerate(cases):
            if time.monotonic() > end:
                counts["skipped"] = len(cases) - i
                print(f"SKIPPED {len(cases) - i} cases: past the budget of {budget:g} s")
                break
            scratch = Path(root) / f"case{i}"
            scratch.mkdir()
            t0 = time.monotonic()
            try:
                outcome = fn(scratch)
            except Exception as exc:  # a case that breaks is a traceback
                outcome = "traceback: " + "".join(
                    traceback.format_exception_only(type(exc), exc)).strip()
            counts["cases"] += 1
            if outcome is not None:
                kind = outcome.split(":", 1)[0]
                counts[{"traceback": "tracebacks"}.get(kind, kind) if kind in (
                    "traceback", "silent", "lost") else "silent"] += 1
                print(f"FAIL {name}: {outcome}", flush=True)
            elif verbose:
                print(f"ok   {name} ({time.monotonic() - t0:.1f} s)", flush=True)
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget", type=float, default=1800.0, help="seconds for the whole set")
    ap.add_argument("--fuzz", type=int, default=60,
                    help="config fuzz cases (key, extreme value), drawn at random; 0 = all")
    ap.add_argument("--only", default="", help="run only the cases whose name contains this")
    ap.add_argument("-v", "--verbose", action="store_true", help="a line per case")
    args = ap.parse_args()
    cases = (config_cases() + log_cases() + process_cases() + socket_cases()
             + fuzz_cases(args.fuzz))
    if args.only:
        cases = [c for c in cases if args.only in c[0]]
    counts = replay(cases, args.budget, args.verbose)
    print(f"cases {counts['cases']} / tracebacks {counts['tracebacks']} / silent "
          f"{counts['silent']} / lost {counts['lost']}"
          + (f" / skipped {counts['skipped']}" if counts["skipped"] else ""))
    return 1 if any(counts[k] for k in ("tracebacks", "silent", "lost", "skipped")) else 0


if __name__ == "__main__":
    sys.exit(main())
