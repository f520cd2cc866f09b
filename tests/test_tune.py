"""``ecp210 tune``: the search space maps onto valid configurations, the objective ranks the
physics right, and a small search is reproducible, improves on its start, writes a config
``ecp210 run --config`` takes and resumes after an interruption as if never stopped."""

from __future__ import annotations

import math
import pickle
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

import ecp210
from ecp210.errors import ConfigError
from ecp210.rig.cli.main import main
from ecp210.rig.lab.experiment import EXPERIMENTS, experiment_config, variant_of
from ecp210.rig.lab.sweep import METRICS, Grid, sweep

pytest.importorskip("cma")

from ecp210.control.registry import laws
from ecp210.rig.lab.knobs import candidate, knob_values, knobs_of
from ecp210.rig.lab.objective import Objective
from ecp210.rig.lab.tune import Setup, base_config, load_state, stopped

pytestmark = pytest.mark.xdist_group("test_tune")
"""The module's fixtures are built once: its tests run on one worker (pytest-xdist)."""

ROBUST = Path(__file__).parents[1] / "configs" / "robust.toml"


def start_file(tmp: Path) -> Path:
    """configs/robust.toml without the q3 integral (cart 2 then stalls ~1 mm short at
    105 N/m) and with M = 0.3 N in (18), so that beta < 0.4 m/s² is refused."""
    lines = ROBUST.read_text(encoding="utf-8").splitlines()
    swap = {"ki3": "ki3 = 0.0", "beta": "beta = 0.5\nw1_bound = 0.3"}
    text = "\n".join(swap.get(ln.split(" ")[0], ln) for ln in lines)
    p = tmp / "start.toml"
    p.write_text(text, encoding="utf-8")
    assert ecp210.load_config(p).controller.ki3 == 0.0
    assert ecp210.load_config(p).controller.w1_bound == 0.3
    return p


def test_knobs_round_trip_through_normalised_coordinates() -> None:
    for k in (k for law in laws() for k in law.knobs):
        for v in (k.lo, k.hi, k.value(0.37)):
            assert k.value(k.coord(v)) == pytest.approx(v, rel=1e-5)
        assert k.coord(k.hi * 10) == 1.0 and k.coord(k.lo / 10 if k.log else k.lo - 1) == 0.0


def test_the_start_is_the_point_the_search_starts_from() -> None:
    base = base_config(Setup(start="robust", duration=1.0))
    z0 = [k.coord(v) for k, v in zip(knobs_of(base), knob_values(base), strict=True)]
    cfg = candidate(base, z0)
    robust = ecp210.load_config("robust")
    assert cfg.controller == robust.controller
    assert cfg.observer == robust.observer
    assert cfg.hinf.P == robust.hinf.P and cfg.hinf.g2 == "e1"
    assert cfg.plant == ecp210.load_config("paper").plant


def test_a_candidate_violating_the_sliding_condition_is_refused(tmp_path: Path) -> None:
    base = base_config(Setup(start=str(start_file(tmp_path)), duration=1.0))
    z = [k.coord(v) for k, v in zip(knobs_of(base), knob_values(base), strict=True)]
    z[0] = 0.0  # beta = 0.2 < (Fc1 + M)/m1 = 0.4
    with pytest.raises(ConfigError, match="sliding condition"):
        candidate(base, z)


def metrics(**cols: float) -> np.ndarray:
    row = dict.fromkeys(METRICS, 0.0) | {"settle_time": 1.0, "u_max": 1.0, "chattering": 10.0}
    row |= cols
    return np.array([[row[m] for m in METRICS]])


def test_objective_is_the_worst_settling_plus_penalties() -> None:
    obj = Objective(u_max=5.0, chattering=100.0)
    good = np.concatenate([metrics(settle_time=0.5), metrics(settle_time=1.5)])
    assert obj.evaluate(good, 10.0)["f"] == 1.5
    # a scenario out of the band counts as the whole duration, plus 10 x the failed share,
    # plus the error's excess over the band in bands (1 mm: one band over), at most 10
    off = np.concatenate([metrics(settle_time=0.5), metrics(steady_error=1e-3)])
    assert obj.evaluate(off, 10.0)["f"] == pytest.approx(10.0 + 10 * 0.5 + 1.0)
    far = np.concatenate([metrics(settle_time=0.5), metrics(steady_error=0.1)])
    assert obj.evaluate(far, 10.0)["f"] == pytest.approx(10.0 + 10 * 0.5 + 10.0)
    never = np.concatenate([metrics(), metrics(settle_time=math.nan)])
    assert obj.evaluate(never, 4.0)["failed"] == 1
    fault = np.concatenate([metrics(), metrics(faults=1.0)])
    assert obj.evaluate(fault, 4.0)["f"] == pytest.approx(4.0 + 5.0)
    # a peak force 20 % over the bound, chattering twice the bound
    assert obj.evaluate(metrics(u_max=6.0), 4.0)["f"] == pytest.approx(1.0 + 2.0)
    assert obj.evaluate(metrics(chattering=200.0), 4.0)["f"] == pytest.approx(1.0 + 10.0)
    with pytest.raises(ConfigError, match="u_max"):
        Objective(u_max=0.0)
    # a tighter steady-error bound fails a scenario the band passes (0.4 mm: 0.3 mm bound)
    inside = np.concatenate([metrics(settle_time=0.5), metrics(steady_error=4e-4)])
    assert obj.evaluate(inside, 10.0)["f"] == 1.0
    tight = Objective(max_error=3e-4, u_max=5.0, chattering=100.0).evaluate(inside, 10.0)
    assert tight["failed"] == 1 and tight["f"] == pytest.approx(10.0 + 5.0 + 4 / 3 - 1)


@pytest.mark.parametrize("argv, what", [
    (["--seed", "0"], "--seed"),
    (["--budget", "0"], "--budget"),
    (["--sigma", "2"], "--sigma"),
    (["--popsize", "1"], "--popsize"),
    (["--n", "0", "1", "1", "1"], "4 positive integers"),
    (["--axis", "k=1:2"], "[lo, hi, points]"),
    (["--axis", "k=a:2:3"], "NAME=LO:HI:N"),
    (["--axis", "spring=1:2:3"], "unknown axis"),
    (["--max-error", "0"], "max_error"),
    (["--duration", "-1"], "--duration"),
    (["--u-max", "-1"], "u_max"),
    (["--cluster", "nowhere"], "--cluster"),
    (["--start", "no-such-controller"], "variant"),
    (["--jobs", "0"], "jobs"),
    (["--race-first", "0"], "--race-first"),
])
def test_bad_options_exit_2(argv: list[str], what: str, tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["tune", "--n", "1", "1", "1", "1", "--duration", "0.5",
               "--out", str(tmp_path / "t.toml"), *argv])
    assert rc == 2
    err = capsys.readouterr().err
    assert what in err and len(err.strip().splitlines()) == 1


def test_resume_without_a_checkpoint_exits_2(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "--resume", "--out", str(tmp_path / "t.toml")]) == 2
    assert "checkpoint" in capsys.readouterr().err


ARGS = ["--n", "2", "1", "1", "1", "--duration", "3", "--budget", "19", "--popsize", "6",
        "--backend", "runs", "--seed", "3"]


def tune_cli(tmp: Path, name: str) -> tuple[int, Path]:
    out = tmp / f"{name}.toml"
    return main(["tune", *ARGS, "--start", str(start_file(tmp)), "--out", str(out)]), out


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("tune")
    rc, out = tune_cli(tmp, "a")
    assert rc == 0
    return tmp, out


@pytest.mark.slow
def test_tune_improves_on_its_start_and_writes_a_config_run_takes(reference) -> None:  # type: ignore[no-untyped-def]
    _, out = reference
    state = load_state(str(out) + ".ckpt")
    assert state.evals == 19 and state.generation == 3
    # the start leaves cart 2 stalled ~1 mm short at 105 N/m (configs/robust.toml, item 4):
    # out of the band, so f = duration + 10 * 1/2 + the error's excess in bands
    s0 = state.start_score
    assert s0["failed"] == 1 and 0.7e-3 < s0["worst_error"] < 1.2e-3
    assert s0["f"] == pytest.approx(3.0 + 5.0 + s0["worst_error"] / 5e-4 - 1.0)
    best = state.best.score
    assert best["f"] < s0["f"] and best["worst_error"] < s0["worst_error"]
    # the file is a config: its settings are the best candidate's, its provenance in comments
    text = out.read_text(encoding="utf-8")
    for word in ("seed 3", "budget 19", "Objective:", "grid 2 x 1 x 1 x 1", "sigma0 0.1"):
        assert word in text
    assert tomllib.loads(text).keys() == {"controller", "observer", "hinf"}
    cfg = ecp210.load_config(out)
    assert cfg.controller.ki3 == state.best.settings["ki3"]
    assert cfg.observer.k1 == cfg.observer.k5 == state.best.settings["k1=k5"]
    # and `run` of it on the grid's plants gives the errors the search scored
    errs = []
    for k in (105.0, 375.0):
        plant = cfg.with_overrides(plant={"k": k}, loop={"clock": "lockstep"})
        res = ecp210.run(plant, duration=3.0, out="")
        assert res.status == "completed"
        errs.append(res.metrics().steady_error)
    assert max(errs) == best["worst_error"]


@pytest.mark.slow
def test_tune_is_reproducible_with_the_same_seed(reference) -> None:  # type: ignore[no-untyped-def]
    tmp, out = reference
    rc, again = tune_cli(tmp, "b")
    assert rc == 0
    a, b = load_state(str(out) + ".ckpt"), load_state(str(again) + ".ckpt")
    assert a.best.z == b.best.z and a.best.score == b.best.score and a.history == b.history
    assert out.read_text().split("# Command")[0] == again.read_text().split("# Command")[0]


@pytest.mark.slow
def test_an_interrupted_search_resumes_as_if_never_stopped(reference) -> None:  # type: ignore[no-untyped-def]
    tmp, out = reference
    c = tmp / "c.toml"
    cmd = [sys.executable, "-m", "ecp210.rig.cli.main", "tune", *ARGS, "--start",
           str(start_file(tmp)), "--out", str(c)]
    # SIGINT as an interactive shell leaves it: a pytest started in the background (`&`)
    # passes it on ignored, and the search would never hear the Ctrl-C
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    ck = Path(str(c) + ".ckpt")
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if ck.is_file() and load_state(ck).generation >= 1:
            proc.send_signal(signal.SIGINT)
            break
        time.sleep(0.1)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "--resume" in err
    stopped = load_state(ck)
    assert 1 <= stopped.generation < 3
    # different settings are refused; the same command with --resume finishes the search
    assert main(["tune", *ARGS, "--seed", "4", "--start", str(start_file(tmp)), "--out", str(c),
                 "--resume"]) == 2
    rc = main(["tune", *ARGS, "--start", str(start_file(tmp)), "--out", str(c), "--resume"])
    assert rc == 0
    a, r = load_state(str(out) + ".ckpt"), load_state(ck)
    assert r.generation == 3 and r.history == a.history
    assert r.best.z == a.best.z and r.best.score == a.best.score


def test_the_shipped_tuned_config_beats_robust_on_the_corners() -> None:
    """configs/tuned.toml (searched from the paper's settings on the 16 corners of the sweep
    grid, 10 s each, then kept by a search on the whole grid): every corner settles, its
    steady error inside the 0.3 mm it was asked for, and its worst settling time beats
    robust's by more than 0.2 s (the header: 1.439 s against 1.723 s; robust's worst case of
    the full grid is on a corner)."""
    grid = Grid.make((2, 2, 2, 2))
    worst = {}
    for name in ("robust", "tuned"):
        cfg = experiment_config(EXPERIMENTS[0], variant_of(name), 10.0)
        res = sweep(cfg, grid, name=name)
        assert res.passed().all(), name
        worst[name] = float(np.max(res.metric("settle_time")))
        if name == "tuned":
            assert float(np.max(res.metric("steady_error"))) <= 3e-4
    assert worst["tuned"] < worst["robust"] - 0.2


@pytest.mark.slow
def test_the_shipped_tuned_config_passes_the_whole_grid_it_was_searched_on() -> None:
    """The whole grid (1000 plants, 10 s each), where configs/tuned.toml's header says a
    search of 1500 evaluations kept it: every scenario passes, the steady error inside
    0.3 mm, the peak force within the objective's 5 N, the worst settle the header's 1.439 s,
    more than 0.2 s below robust's on the corners alone (a lower bound of robust's over the
    grid: 1.723 s, on a corner)."""
    res = sweep(experiment_config(EXPERIMENTS[0], variant_of("tuned"), 10.0), Grid.make(),
                name="tuned")
    assert res.passed().all()
    assert float(np.max(res.metric("steady_error"))) <= 3e-4
    assert float(np.max(res.metric("u_max"))) <= 5.0
    corners = sweep(experiment_config(EXPERIMENTS[0], variant_of("robust"), 10.0),
                    Grid.make((2, 2, 2, 2)), name="robust")
    worst = float(np.max(res.metric("settle_time")))
    assert worst <= 1.44 and worst < float(np.max(corners.metric("settle_time"))) - 0.2


@pytest.mark.parametrize("module, argv, extra", [
    ("cma", [], "ecp210[tune]"),
    ("distributed", ["--cluster", "local:1"], "ecp210[cluster]"),
])
def test_without_the_optional_package_one_line_says_what_to_install(
        module: str, argv: list[str], extra: str, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # import raises ImportError
    rc = main(["tune", "--n", "1", "1", "1", "1", "--duration", "0.5", "--out",
               str(tmp_path / "t.toml"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and f"pip install '{extra}'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "t.toml").exists()


def test_tune_takes_the_sweep_grid_options(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """``--n`` and ``--axis`` as ``experiment sweep`` takes them: a fifth axis (encoder noise)
    and one k point give 2 scenarios, named in the file's provenance."""
    out = tmp_path / "t.toml"
    rc = main(["tune", "--n", "1", "1", "1", "1", "--axis", "noise=0:2e-6:2", "--duration",
               "0.5", "--budget", "3", "--popsize", "2", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    head = out.read_text(encoding="utf-8")
    assert "grid 1 x 1 x 1 x 1 x 2 = 2 (k 105-105, fc 1-1, w1 0-0, m2 1-1, noise 0-2e-06)" in head


def test_a_search_cma_es_ends_before_its_budget_says_why(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    out = tmp_path / "t.toml"
    argv = ["tune", "--n", "1", "1", "1", "1", "--duration", "0.5", "--popsize", "4",
            "--out", str(out)]
    assert main([*argv, "--budget", "5"]) == 0
    assert "ended at" not in capsys.readouterr().out  # the budget ended it
    ck = Path(str(out) + ".ckpt")
    state = load_state(ck)
    assert stopped(state, 5) == ""
    state.es.opts["maxiter"] = 1  # cma's own criterion, met after its 1 generation
    ck.write_bytes(pickle.dumps(state))
    assert main([*argv, "--budget", "100", "--resume"]) == 0
    assert ("ended at 5 of 100 evaluations: CMA-ES stopped it (maxiter)"
            in capsys.readouterr().out)
    assert "1 generations of 4; CMA-ES stopped it (maxiter))" in out.read_text(encoding="utf-8")
    assert load_state(ck).evals == 5
