"""Build of ecp210 (metadata in pyproject.toml): pure Python, plus the tick's modules
(``ecp210.native.COMPILED``) compiled with mypyc when possible.

``ECP210_COMPILE=auto`` (default): compile; if that fails (no C compiler, no mypyc), warn and
install pure Python. ``ECP210_COMPILE=1``: fail the install instead. ``ECP210_COMPILE=0``: pure
Python, and an in-place build removes the compiled files of an earlier one. An in-place
(editable) build records the SHA-256 of each compiled source, so an edited module runs as
pure Python, with a warning, until the next build (``ecp210/native.py``).
"""

from __future__ import annotations

import json
import os
import runpy
import shutil
import sys
import tomllib
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
NATIVE = runpy.run_path(str(ROOT / "ecp210" / "native.py"))
COMPILED: tuple[str, ...] = NATIVE["COMPILED"]
GROUP: str = NATIVE["GROUP"]
RECORD: Path = NATIVE["RECORD"]
PACKAGE_DIR: dict[str, str] = tomllib.loads((ROOT / "pyproject.toml").read_text())[
    "tool"]["setuptools"]["package-dir"]
MODE = os.environ.get("ECP210_COMPILE", "auto")
if MODE not in ("auto", "0", "1"):
    sys.exit(f"ECP210_COMPILE = {MODE!r}: must be auto, 0 or 1")
STAGE = ROOT / "build" / "mypyc-src"


def source(module: str) -> Path:
    """The file of an ``ecp210.*`` module in this tree (the package-dir mapping)."""
    package, _, leaf = module.rpartition(".")
    return ROOT / PACKAGE_DIR[package] / f"{leaf}.py"


def say(text: str) -> None:
    print(f"ecp210 build: {text}", file=sys.stderr)


def remove_inplace() -> None:
    """Delete the compiled files and the record an earlier in-place build left in the tree:
    every extension module in the package folders (ecp210 has no others), so that a module
    dropped from ``COMPILED`` cannot shadow its source either."""
    RECORD.unlink(missing_ok=True)
    for folder in set(PACKAGE_DIR.values()):
        for path in (ROOT / folder).iterdir():
            if path.suffix in (".so", ".pyd"):
                path.unlink()


def stage() -> list[str]:
    """Copy the sources under their installed names (``build/mypyc-src/ecp210/...``): mypyc
    names modules by their folders, and ours are mapped (``rig/`` is ``ecp210.rig``)."""
    shutil.rmtree(STAGE, ignore_errors=True)
    for package, folder in PACKAGE_DIR.items():
        dst = STAGE.joinpath(*package.split("."))
        dst.mkdir(parents=True, exist_ok=True)
        for py in (ROOT / folder).glob("*.py"):
            shutil.copy2(py, dst / py.name)
    return [str(STAGE.joinpath(*m.split(".")).with_suffix(".py")) for m in COMPILED]


def extensions() -> list:
    if MODE == "0":
        return []
    try:
        from mypyc.build import mypycify

        return mypycify(["--ignore-missing-imports", "--follow-imports=silent", *stage()],
                        group_name=GROUP, opt_level="3")
    except BaseException as exc:  # mypyc exits through SystemExit on type errors
        if MODE == "1":
            raise
        say(f"mypyc unavailable or failed ({type(exc).__name__}: {exc}); pure Python")
        return []


class BuildExt(build_ext):
    """Falls back to pure Python when compiling fails (``auto``); records the sources of an
    in-place build."""

    def run(self) -> None:
        inplace = self.inplace or getattr(self, "editable_mode", False)  # run() resets inplace
        if inplace:
            remove_inplace()
        try:
            super().run()
        except Exception as exc:
            if MODE == "1":
                raise
            say(f"compiling the tick failed ({type(exc).__name__}: {exc}); pure Python")
            self.extensions = []
            if inplace:
                remove_inplace()
            return
        if self.extensions and inplace:
            sources = {str(source(m)): NATIVE["digest"](source(m)) for m in COMPILED}
            RECORD.write_text(json.dumps({"sources": sources}, indent=1) + "\n")
            say(f"compiled {len(COMPILED)} modules with mypyc (in place)")


EXTENSIONS = extensions()
if not EXTENSIONS and {"build_ext", "develop", "editable_wheel"} & set(sys.argv):
    remove_inplace()

setup(ext_modules=EXTENSIONS, cmdclass={"build_ext": BuildExt})
