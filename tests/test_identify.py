"""System identification: the estimator on synthetic data with a known answer (the SIL plant
stepped directly, its parameters never shown to the fit), the force scale's identifiability,
bad input, and ``ecp210 identify`` on a SIL plant the config's model does not know (issue 16)."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

import ecp210
from ecp210.errors import ConfigError
from ecp210.rig.cli.main import main
from ecp210.rig.config import Config, dump_config
from ecp210.rig.lab.excitation import Excitation, ExcitationSettings
from ecp210.rig.lab.identify import Fit, Kernel, Record, fit
from ecp210.rig.lab.metrics import settle_time, steady_error
from ecp210.sample import Sample
from ecp210.sim.plant import Plant
from ecp210.sim.settings import PlantSettings

TRUE = {"m1": 1.35, "m2": 0.9, "k": 240.0, "sigma01": 8.0, "sigma02": 14.0, "fc1": 0.16,
        "fc2": 0.07, "c": 0.008}
"""A plant away from Table 1 (k −36 %, m1 +35 %, m2 +50 %, Fc +60 % / −30 %, c −20 %)."""
COUNTS = 226_000.0


def synthetic(duration: float = 12.0, *, scale: float = 1.0, dm1: float = 0.0,
              noise: float = 0.0, seed: int = 0, dt: float = 1e-3,
              missed: frozenset[int] = frozenset(), **exc: float) -> Record:
    """The excitation in closed loop on the plant of TRUE (masses + ``dm1``): the controller
    commands ``u``, the plant gets ``scale * u``; positions quantised to the encoder (plus
    Gaussian noise of ``noise`` m). The record holds what a log holds: t, x1, x2, u. At the
    ``missed`` ticks the host neither reads nor writes: the box holds the last command and the
    tick is not in the record."""
    plant = Plant(PlantSettings(**{**TRUE, "m1": TRUE["m1"] + dm1}))
    law = Excitation(ExcitationSettings(duration=duration, seed=seed, **exc))
    rng = np.random.default_rng(seed + 1)
    n = round(duration / dt)
    t, x1, x2, u = (np.zeros(n) for _ in range(4))

    def read(k: int) -> Sample:
        st = plant.state
        p1, p2 = (np.round(np.array([st.x1, st.x2]) * COUNTS) / COUNTS
                  + noise * rng.standard_normal(2))
        return Sample(k, k * dt, float(p1), float(p2))

    law.reset(read(0))
    held = 0.0
    for k in range(n):
        if k not in missed:
            s = read(k)
            held = law.step(s.t, s).u
            t[k], x1[k], x2[k], u[k] = s.t, s.x1, s.x2, held
        plant.step(scale * held, dt)
    keep = np.setdiff1d(np.arange(n), np.fromiter(missed, int, len(missed)))
    return Record(t[keep], x1[keep], x2[keep], u[keep], dm1=dm1, name="synthetic")


def test_kernel_moves_the_derivatives_onto_itself() -> None:
    """w * x'' = w'' * x and w * x' = w' * x (integration by parts), for x = sin(5 t) + t²/2,
    and w * u of a held u is the integral of w over each hold interval."""
    dt = 1e-3
    ker = Kernel.of(0.08, dt)
    t = np.arange(2000) * dt
    x, v, a = np.sin(5 * t) + t * t / 2, 5 * np.cos(5 * t) + t, 1 - 25 * np.sin(5 * t)
    for order, deriv in ((1, v), (2, a)):
        assert np.max(np.abs(ker.apply(x, order) - ker.apply(deriv, 0))) < 1e-4
    assert abs(ker.apply(np.ones(200), 0)[0] - 1.0) < 1e-9  # unit area
    u = np.where(np.arange(2000) % 50 < 25, 1.0, -1.0)  # a square wave held per tick
    fine = np.repeat(u, 10)[:-9]  # the same held signal sampled 10 times finer
    exact = np.convolve(fine, Kernel.of(0.08, dt / 10).w[0], "valid")[::10]
    assert np.max(np.abs(ker.held(u)[: len(exact)] - exact[: len(ker.held(u))])) < 0.02


@pytest.fixture(scope="module")
def clean() -> Record:
    return synthetic()


def rel(fitted: Fit, name: str) -> float:
    return abs(fitted.params[name].value / TRUE[name] - 1.0)


def test_fit_recovers_a_plant_it_was_never_told(clean: Record) -> None:
    f = fit([clean], bootstrap=50)
    for name in ("m1", "m2", "k", "sigma01", "sigma02"):
        assert rel(f, name) < 0.01, (name, f.params[name])
    for name in ("fc1", "fc2"):
        assert rel(f, name) < 0.03, (name, f.params[name])
    assert abs(f.params["c"].value - TRUE["c"]) < 5e-5
    assert abs(f.params["offset"].value) < 5e-5  # encoders zeroed at the centre of the gap
    assert min(f.r2) > 0.999 and f.rms[0] < 0.02 and f.rms[1] < 0.02
    for name, est in f.params.items():  # every interval brackets its estimate
        assert est.lo <= est.value <= est.hi, name
    mech = f.mechanics()
    assert mech.k == f.params["k"].value and mech.c == f.params["c"].value


def test_the_gap_and_the_encoder_offset_are_found() -> None:
    rec = synthetic(10.0)
    shifted = Record(rec.t, rec.x1 + 0.002, rec.x2, rec.u)  # encoder 1 zeroed 2 mm off centre
    f = fit([shifted], bootstrap=0)
    assert abs(f.params["offset"].value - 0.002) < 5e-5
    assert abs(f.params["c"].value - TRUE["c"]) < 5e-5
    assert rel(f, "k") < 0.01


def test_short_runs_of_missed_ticks_are_bridged_and_a_long_gap_splits(clean: Record) -> None:
    """A busy host misses a few ticks at a time (the box holds the command): 300 runs of 1-5
    missed ticks in 12 s leave no stretch a kernel window long, so they are bridged; 150
    missed in a row split the record (a window across them would be an outlier row)."""
    rng = np.random.default_rng(7)
    starts = np.sort(rng.choice(np.arange(200, 11_500, 20), 300, replace=False))
    missed = {int(a) + j for a in starts for j in range(int(rng.integers(1, 6)))}
    missed |= set(range(6000, 6150))
    gappy = synthetic(missed=frozenset(missed))
    assert len(gappy.t) == len(clean.t) - len(missed)
    f, ref = fit([gappy], bootstrap=0), fit([clean], bootstrap=0)
    assert min(f.rows) > 0.9 * min(ref.rows)  # only the long gap's windows are lost
    for name in ("m1", "m2", "k", "sigma01", "sigma02"):
        assert rel(f, name) < 0.01, (name, f.params[name])
    assert abs(f.params["c"].value - TRUE["c"]) < 1e-4
    assert min(f.r2) > 0.999 and max(f.rms) < 0.02  # as good as a record without a gap


def test_intervals_widen_with_encoder_noise_and_measure_the_error() -> None:
    quiet = fit([synthetic(10.0, seed=3)], bootstrap=100)
    noisy = fit([synthetic(10.0, seed=3, noise=2e-5)], bootstrap=100)  # 4.5 counts rms
    for name in ("k", "m1", "m2", "fc1", "fc2"):
        q, n = quiet.params[name], noisy.params[name]
        assert n.hi - n.lo > q.hi - q.lo, name
        assert rel(noisy, name) < 0.03, (name, n)
        assert abs(n.value - TRUE[name]) < 2 * (n.hi - n.lo), (name, n)
    assert noisy.rms[0] > quiet.rms[0] and noisy.r2[0] < quiet.r2[0]


def test_the_force_scale_is_not_identifiable_from_one_loading() -> None:
    weak = synthetic(10.0, scale=0.8)  # the amplifier gives 80 % of the command
    f = fit([weak], bootstrap=0)  # assumed 1: every parameter comes out divided by 0.8
    for name in ("m1", "m2", "k", "sigma01"):
        assert abs(f.params[name].value * 0.8 / TRUE[name] - 1.0) < 0.01, name
    with pytest.raises(ConfigError, match="force scale is not identifiable"):
        fit([weak], scale=None)


def test_a_known_added_mass_fixes_the_force_scale() -> None:
    plain = synthetic(10.0, scale=0.8, seed=1)
    loaded = synthetic(10.0, scale=0.8, dm1=0.5, seed=2)
    f = fit([plain, loaded], scale=None, bootstrap=50)
    assert abs(f.params["scale"].value - 0.8) < 0.01
    assert f.params["scale"].lo < f.params["scale"].hi
    for name in ("m1", "m2", "k"):
        assert rel(f, name) < 0.015, (name, f.params[name])


def test_no_motion_is_refused_in_one_line() -> None:
    rec = synthetic(3.0, amplitude=1e-4, dither=0.0, kp=10.0)  # below stiction: nothing moves
    with pytest.raises(ConfigError, match="samples with the cart sliding") as err:
        fit([rec])
    assert "\n" not in str(err.value)


def test_experiment_refused_outside_the_safety_window() -> None:
    cfg = ecp210.load_config("paper")
    with pytest.raises(ConfigError, match="outside the \\[safety\\] window"):
        ExcitationSettings(amplitude=0.03).check(cfg.safety)
    with pytest.raises(ConfigError, match="force_limit"):
        ExcitationSettings(dither=9.5).check(cfg.safety)
    with pytest.raises(ConfigError, match="amplitude"):
        ExcitationSettings(amplitude=-0.01)


def _one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str], what: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and what in err, err


def test_cli_bad_input_exits_2_with_one_line(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other.mcap"  # an MCAP log of another program: no tick signals
    with open(other, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/other", message_encoding="json", schema_id=sid)
        for i in range(10):
            w.add_message(cid, log_time=i, data=json.dumps({"a": i}).encode(), publish_time=i)
        w.finish()
    out = str(tmp_path / "id.toml")
    _one_line_exit_2(capsys, ["identify", "--from", str(other), "--out", out], "has no t, x1")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    _one_line_exit_2(capsys, ["identify", "--from", str(text), "--out", out], "not an MCAP")
    bad = tmp_path / "bad.toml"
    bad.write_text("[model]\nmass = 1.0\n")
    _one_line_exit_2(capsys, ["identify", "--config", str(bad), "--out", out], "'mass'")
    _one_line_exit_2(capsys, ["identify", "--amplitude", "0.035", "--out", out], "[safety]")
    _one_line_exit_2(capsys, ["identify", "--from", str(other), "--added-mass", "half",
                              "--out", out], "--added-mass")
    assert not Path(out).exists()


def test_cli_refuses_a_log_without_motion(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    still = tmp_path / "still.mcap"  # 0 N all along: pd1 at its setpoint from rest
    res = ecp210.run(ecp210.load_config("paper").with_overrides(
        controller={"type": "pd1", "x2d": 0.0}), out=still, duration=2.0, handle_signals=False)
    assert res.exit_code == 0
    _one_line_exit_2(capsys, ["identify", "--from", str(still), "--out",
                              str(tmp_path / "id.toml")], "samples with the cart sliding")


DONE_PLANT = {"k": 225.0, "m1": 1.4, "m2": 0.84, "fc1": 0.15, "fc2": 0.13,
              "encoder": {"noise": 5e-6, "seed": 3}}
"""The done-when plant: k −40 %, m1 +40 %, m2 +40 %, Fc1 +50 %, Fc2 +30 % against Table 1,
encoders with 5 µm of noise (about a count) on top of their quantisation."""


def _settle(cfg: Config) -> tuple[float, float]:
    r = ecp210.run(cfg, out="", duration=6.0, handle_signals=False)
    assert r.exit_code == 0
    t, x2 = r.data[:, r.fields.index("t")], r.data[:, r.fields.index("x2")]
    return settle_time(t, x2, r.x2d), steady_error(t, x2, r.x2d)


@pytest.mark.slow
def test_identify_on_sil_recovers_the_plant_and_the_model_settles(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ecp210.load_config("robust").with_overrides(plant=DONE_PLANT)
    assert base.model.k == 375.0 and base.model.m1 == 1.0  # the config's model: Table 1
    cfg_file = tmp_path / "rig.toml"
    cfg_file.write_text(dump_config(base))
    out, log = tmp_path / "identified.toml", tmp_path / "identify.mcap"
    assert main(["identify", "--config", str(cfg_file), "--save", str(log),
                 "--out", str(out), "--bootstrap", "50"]) == 0
    printed = capsys.readouterr()
    assert "R²" in printed.out and "95% interval" in printed.out
    assert re.search(r"k 375 -> 22\d(\.\d+)? \(-40 %\)", printed.out)  # vs the config's [model]
    assert "identification experiment" in printed.err and "bootstrap 50/50" in printed.err
    ident = ecp210.load_config(out)  # what `ecp210 run --config` takes
    model = ident.model
    truth = base.plant
    for name in ("k", "m1", "m2"):
        assert abs(getattr(model, name) / getattr(truth, name) - 1) < 0.10, name
    for name in ("fc1", "fc2"):
        assert abs(getattr(model, name) / getattr(truth, name) - 1) < 0.25, name
    assert ident.plant == truth  # --out is the --config with [model] replaced
    log_cfg = ecp210.read_log(log).config
    assert log_cfg["plant"]["k"] == 225.0  # the experiment ran on the unknown plant
    tables = tomllib.loads(out.read_text())
    assert set(tables["model"]) == set(truth.mechanics().to_dict())

    true_model = base.with_overrides(model=truth.mechanics().to_dict())
    settle_id, err_id = _settle(ident)
    settle_true, err_true = _settle(true_model)
    assert settle_id < 2.0 and settle_true < 2.0
    assert abs(settle_id - settle_true) < 0.1
    assert err_id < 5e-4 and err_true < 5e-4
    # a design from the model (pole placement) reproduces the true model's run only when the
    # model is right: the Table-1 model settles 0.5 s off, the identified one within 20 ms
    place = {"controller": {"type": "place"}}
    paper = ecp210.load_config("paper").with_overrides(plant=DONE_PLANT, **place)
    s_true = _settle(paper.with_overrides(model=truth.mechanics().to_dict()))[0]
    s_id = _settle(paper.with_overrides(model=model.to_dict()))[0]
    s_table1 = _settle(paper)[0]
    assert abs(s_id - s_true) < 0.02 and abs(s_table1 - s_true) > 0.2


def test_cli_live_experiment_writes_a_config_run_takes(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    out, log = tmp_path / "id.toml", tmp_path / "exp.mcap"
    argv = ["identify", "--duration", "8", "--bootstrap", "20", "--save", str(log),
            "--out", str(out), "--plant"]
    assert main(argv) == 0
    ident = ecp210.load_config(out)
    table1 = ecp210.load_config("paper").plant  # the SIL plant of the default config
    assert abs(ident.model.k / table1.k - 1) < 0.05 and abs(ident.model.m2 / table1.m2 - 1) < 0.05
    assert ident.plant.mechanics() == ident.model  # --plant: the SIL twin
    events = [e.kind for e in ecp210.read_log(log).events]
    assert events[0] == "start" and "stop" in events and "fault" not in events
    capsys.readouterr()
    # the same log again: --out exists (no --force), then --added-mass for a second log
    _one_line_exit_2(capsys, [*argv[:1], "--from", str(log), "--out", str(out)], "--force")
    _one_line_exit_2(capsys, ["identify", "--from", str(log), "--added-mass", "0,0",
                              "--added-mass", "0.5,0", "--out", str(tmp_path / "b.toml")],
                     "once per log")
    _one_line_exit_2(capsys, ["identify", "--from", str(log), "--dither", "1",
                              "--out", str(tmp_path / "b.toml")], "not with --from")


def test_a_fault_in_the_experiment_is_logged_and_exits_1(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "slow.toml"
    cfg.write_text("[safety]\nv_limit = 0.02\n")  # the excitation moves cart 1 faster
    log, out = tmp_path / "exp.mcap", tmp_path / "id.toml"
    assert main(["identify", "--config", str(cfg), "--duration", "4", "--save", str(log),
                 "--out", str(out)]) == 1
    assert "fault" in capsys.readouterr().err
    kinds = [e.kind for e in ecp210.read_log(log).events]
    assert "fault" in kinds and not out.exists()


@pytest.mark.slow
def test_identify_in_real_time_through_the_driver_url(tmp_path: Path) -> None:
    cfg = tmp_path / "rt.toml"  # patient limits: a shared VM stalls (gaps become segments)
    cfg.write_text("[plant]\nk = 250.0\nm1 = 1.3\n[driver]\nwatchdog = 0.5\n"
                   "[loop]\nmax_missed = 1000\n[safety]\nstale_ticks = 1000\n")
    out, log = tmp_path / "id.toml", tmp_path / "rt.mcap"
    assert main(["identify", "--config", str(cfg), "--driver", "sim://?lockstep=0",
                 "--duration", "10", "--bootstrap", "20", "--save", str(log),
                 "--out", str(out)]) == 0
    assert ecp210.read_log(log).meta["clock"] == "realtime"
    model = ecp210.load_config(out).model
    assert abs(model.k / 250.0 - 1) < 0.10 and abs(model.m1 / 1.3 - 1) < 0.10
