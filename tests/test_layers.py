"""The dependency direction of docs/design.md, read from every module's imports: control needs
only the core, sim the core and control.model, drivers the core and sim; none of them imports
rig. The core's public facade reaches rig only lazily (``ecp210.run`` and ``python -m``)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = {"ecp210.errors", "ecp210.sample", "ecp210.settings", "ecp210.jit", "ecp210.textfile",
        "ecp210"}

ALLOWED = {
    "control": lambda m: m in CORE or m.startswith("ecp210.control"),
    "sim": lambda m: m in CORE or m.startswith("ecp210.sim") or m == "ecp210.control.model",
    "drivers": lambda m: m in CORE or m.startswith(("ecp210.drivers", "ecp210.sim")),
    "ecp210": lambda m: m in CORE,
}


def imports(path: Path) -> set[str]:
    """The ecp210 modules a file imports, at any depth of its code."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("ecp210")}
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ecp210"):
            out.add(node.module)
    return out


@pytest.mark.parametrize("folder", sorted(ALLOWED))
def test_each_layer_imports_only_what_is_below_it(folder: str) -> None:
    facade = {ROOT / "ecp210" / "__main__.py"}  # the command line: rig on purpose
    bad = {f"{p.relative_to(ROOT)}: {m}" for p in (ROOT / folder).rglob("*.py")
           if p not in facade for m in imports(p) if not ALLOWED[folder](m)}
    assert not bad, sorted(bad)


def test_importing_ecp210_does_not_import_rig() -> None:
    import subprocess
    import sys

    code = "import sys, ecp210; print(any(m.startswith('ecp210.rig') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


def test_a_bare_checkout_imports_every_subpackage(tmp_path: Path) -> None:
    """The layout is static (links inside ``ecp210/``): the checkout alone on ``sys.path``
    imports ``ecp210.rig`` and the others, without the editable install's import hook."""
    import subprocess
    import sys

    code = ("import sys; sys.meta_path[:] = [f for f in sys.meta_path "
            "if 'editable' not in getattr(f, '__module__', '')]; "
            "import ecp210.rig.loop, ecp210.control.kernel, ecp210.drivers.base, "
            "ecp210.sim.plant; print(ecp210.rig.loop.__file__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=False)
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).resolve() == ROOT / "rig" / "loop.py"


@pytest.mark.slow
def test_a_type_checker_resolves_every_ecp210_import(tmp_path: Path) -> None:
    """mypy, as an editor's language server sees the checkout, finds every ``ecp210.*``
    module (type errors are not this test's business; a missing module is)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "mypy", "-p", "ecp210", "--cache-dir",
                          str(tmp_path / "cache")], capture_output=True, text=True, cwd=ROOT,
                         check=False)
    assert out.stdout.rstrip().splitlines()[-1].startswith(("Found", "Success")), out.stdout
    missing = [line for line in out.stdout.splitlines() if 'module named "ecp210' in line]
    assert not missing, missing
