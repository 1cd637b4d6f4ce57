"""Rig logs as labs have them: ``load_log`` (HDF5 / .mat / CSV + MAP), trial selection, ``log convert``
and ``log validate``, the ``known_input`` channel role, import warnings.

Every file is generated in the test (scipy.io.savemat, numpy, the toolkit's own writers). The test on
the measured EMPS pulses run reads ``$NNILC_OPT_DATA_DIR/emps/DATA_EMPS_PULSES.mat`` (default
``<repo>/../shared/data``) and is skipped when the file is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from nnilc_opt import cli
from nnilc_opt.errors import LogFormatError, SignalError
from nnilc_opt import io as logformat
from nnilc_opt.io import hdf5 as _hdf5
from nnilc_opt.rig.identify import IdentificationOptions, identify
from nnilc_opt.io.load import load_log, log_kind, parse_trial_spec, requires_map
from nnilc_opt.io import export_csv, read_campaign, write_campaign
from nnilc_opt.io.mapfile import parse_map
from nnilc_opt.rig.replay import CascadeController, simulate_loop
from nnilc_opt.sim import RigidBodyFriction

REPO = Path(__file__).parents[1]
DATA_DIR = Path(os.environ.get("NNILC_OPT_DATA_DIR", REPO.parent / "shared" / "data"))
EMPS_PULSES = DATA_DIR / "emps" / "DATA_EMPS_PULSES.mat"

TS = 1e-3
P = 2000            # reference period, samples
N = 7000            # 3 complete trials + a partial one of 1000 samples
TRUE = {"M_kg": 95.0, "Fv_Ns_per_m": 200.0, "Fc_N": 20.0, "offset_N": -3.0}
GAINS = {"kp": 160.18, "kv": 243.45, "gtau": 35.15}

MAP = """map_version = "1.0"
format = "{fmt}"
name = "synthetic"
architecture = "serial"
[sampling]
ts = 0.001
time = {{ expr = "t", unit = "s" }}
[channels.reference]
expr = "qg"
from_unit = "m"
unit = "mm"
[channels.measured_output]
expr = "qm"
from_unit = "m"
unit = "mm"
[channels.command]
expr = "vir"
unit = "V"
[channels.learned_signal]
expr = "0"
unit = "mm"
{extra}
[limits]
command = [-10.0, 10.0]
[controller]
type = "emps_cascade_pd"
[controller.parameters]
kp = "{kp}"
kv = "{kv}"
gtau = "{gtau}"
{constants}
[trials]
split = "auto"
"""
ROLE = '[channels.pulses]\nexpr = "pulses"\nunit = "V"\nrole = "known_input"\n'
AS_DISTURBANCE = '[channels.disturbance]\nexpr = "gtau*pulses"\nunit = "N"\n'


def _record() -> dict[str, np.ndarray]:
    """A closed-loop record of the EMPS-type loop with 1.5 V pulses added at the drive input.

    The pulses are inside ``vir`` (the simulated controller output, saturation included) and do not
    repeat with the 2000-sample reference (700-sample period).
    """
    k = np.arange(N)
    ph = 2 * np.pi * (k % P) / P
    r = 0.05 * (1 - np.cos(ph)) + 0.01 * (1 - np.cos(3 * ph))
    pulses = np.where((k + 345) % 700 < 350, 0.0, 1.5)
    ctrl = CascadeController(ts=TS, **GAINS)
    body = RigidBodyFriction.symmetric(TRUE["M_kg"], TRUE["Fv_Ns_per_m"], TRUE["Fc_N"], TRUE["offset_N"])
    sim = simulate_loop(body, ctrl, r, 0.0, 0.0, feedforward_V=pulses)
    assert np.abs(sim.command_V).max() < 10.0       # no saturation: the record is a clean test case
    return {"t": k * TS, "qg": r, "qm": sim.q_m, "vir": sim.command_V, "pulses": pulses}


@pytest.fixture(scope="module")
def record() -> dict[str, np.ndarray]:
    return _record()


def _write_mat(path: Path, rec: dict[str, np.ndarray], **more) -> Path:
    scipy.io.savemat(str(path), {**{k: v[:, None] for k, v in rec.items()}, **GAINS, **more})
    return path


def _write_map(path: Path, extra: str = ROLE, fmt: str = "mat", constants: str = "", **gains) -> Path:
    names = {k: gains.get(k, k) for k in GAINS}
    path.write_text(MAP.format(fmt=fmt, extra=extra, constants=constants, **names), encoding="utf-8")
    return path


@pytest.fixture()
def mat(tmp_path: Path, record) -> Path:
    return _write_mat(tmp_path / "run.mat", record)


@pytest.fixture()
def role_map(tmp_path: Path) -> Path:
    return _write_map(tmp_path / "role.toml")


# ----------------------------------------------------------------- round trips

def test_mat_round_trip_to_hdf5(tmp_path: Path, mat: Path, role_map: Path, record) -> None:
    c = load_log(mat, role_map, include_partial=True)
    assert [tr.n_samples for tr in c.trials] == [P, P, P, N - 3 * P]
    assert [tr.complete for tr in c.trials] == [True, True, True, False]
    assert sum(tr.n_samples for tr in c.trials) == N            # nothing dropped
    np.testing.assert_array_equal(np.concatenate([tr.channels["measured_output"] for tr in c.trials]),
                                  record["qm"] * 1000.0)
    h5 = write_campaign(tmp_path / "run.h5", c)
    assert log_kind(h5) == "hdf5"
    back = load_log(h5, include_partial=True)
    assert back == c and back == read_campaign(h5)              # bit-exact, roles and warnings kept
    assert back.channel_roles == {"pulses": "known_input"}


def test_hdf5_recognised_by_signature_not_suffix(tmp_path: Path, mat: Path, role_map: Path) -> None:
    c = load_log(mat, role_map)
    odd = write_campaign(tmp_path / "run.log", c)
    assert log_kind(odd) == "hdf5" and load_log(odd) == c


def test_foreign_csv_round_trip_to_hdf5(tmp_path: Path, record) -> None:
    src = tmp_path / "lab.csv"
    cols = ["t", "qg", "qm", "vir", "pulses"]
    with open(src, "w", encoding="utf-8") as fh:
        fh.write("# exported by a lab's own logger\n")
        fh.write("t[s],qg[m],qm[m],vir[V],pulses\n")
        for row in zip(*(record[c] for c in cols)):
            fh.write(",".join(repr(float(v)) for v in row) + "\n")
    consts = "[constants]\n" + "\n".join(f"{k}_c = {v}" for k, v in GAINS.items())
    cmap = _write_map(tmp_path / "csv.toml", fmt="csv", constants=consts,
                      **{k: f"{k}_c" for k in GAINS})
    assert requires_map(src)
    c = load_log(src, cmap)
    assert c.trial_indices == (0, 1, 2)                          # partial trial 3 is opt-in
    h5 = write_campaign(tmp_path / "lab.h5", c)
    assert load_log(h5) == c
    mat_c = load_log(_write_mat(tmp_path / "lab.mat", record), _write_map(tmp_path / "m.toml"))
    np.testing.assert_array_equal(c.trial(1).channels["pulses"], mat_c.trial(1).channels["pulses"])


def test_own_csv_export_needs_no_map(tmp_path: Path, mat: Path, role_map: Path) -> None:
    c = load_log(mat, role_map, include_partial=True)
    out = export_csv(c, tmp_path / "own.csv")[0]
    assert not requires_map(out)
    assert load_log(out, include_partial=True) == c


# ----------------------------------------------------------------- trial selection

@pytest.mark.parametrize(("spec", "want"), [
    ("0-2", (0, 1, 2)), ("1,3", (1, 3)), ("0-1,3", (0, 1, 3)), ([2, 0], (0, 2)), (3, (3,)), (" 2 ", (2,)),
])
def test_trial_spec(spec, want) -> None:
    assert parse_trial_spec(spec, [0, 1, 2, 3]) == want


@pytest.mark.parametrize(("spec", "match"), [
    ("2-1", "reversed"), ("a", "not an index"), ("", "empty"), ("0,,1", "not an index"), ([], "empty"),
    ([1.0], "non-negative integer"), (True, "expected"), ("0-5", "trial 4.*no such trial"),
])
def test_trial_spec_errors(spec, match) -> None:
    with pytest.raises(LogFormatError, match=match):
        parse_trial_spec(spec, [0, 1, 2, 3], file="x.mat")


def test_trial_selection_and_partial_opt_in(mat: Path, role_map: Path) -> None:
    assert load_log(mat, role_map).trial_indices == (0, 1, 2)
    assert load_log(mat, role_map, include_partial=True).trial_indices == (0, 1, 2, 3)
    assert load_log(mat, role_map, trials="0-1").trial_indices == (0, 1)
    sel = load_log(mat, role_map, trials="1,3", include_partial=True)
    assert sel.trial_indices == (1, 3) and [tr.complete for tr in sel.trials] == [True, False]
    with pytest.raises(LogFormatError, match=r"run\.mat'.*trial 3, field 'complete'.*1000 of 2000 samples.*"
                                             r"include_partial"):
        load_log(mat, role_map, trials="1,3")
    with pytest.raises(LogFormatError, match=r"run\.mat'.*trial 7, field 'trials'.*no such trial"):
        load_log(mat, role_map, trials=[7])


def test_all_partial_is_refused_without_opt_in(tmp_path: Path, mat: Path, role_map: Path) -> None:
    c = load_log(mat, role_map, trials=[3], include_partial=True)
    h5 = write_campaign(tmp_path / "partial.h5", c)
    with pytest.raises(LogFormatError, match=r"partial\.h5'.*trial 3, field 'complete'.*--include-partial"):
        load_log(h5)
    assert load_log(h5, include_partial=True) == c


# ----------------------------------------------------------------- errors naming file, trial, field

def test_map_required_and_refused(tmp_path: Path, mat: Path, role_map: Path) -> None:
    with pytest.raises(LogFormatError, match=r"run\.mat'.*field 'map'.*--map"):
        load_log(mat)
    h5 = write_campaign(tmp_path / "x.h5", load_log(mat, role_map))
    with pytest.raises(LogFormatError, match=r"x\.h5'.*field 'map'.*need no map"):
        load_log(h5, role_map)
    with pytest.raises(LogFormatError, match=r"nope\.mat'.*does not exist"):
        load_log(tmp_path / "nope.mat", role_map)
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(LogFormatError, match=r"notes\.txt'.*unknown log type"):
        load_log(tmp_path / "notes.txt")


def test_bad_value_in_hdf5_names_file_trial_field(tmp_path: Path, mat: Path, role_map: Path) -> None:
    h5 = write_campaign(tmp_path / "bad.h5", load_log(mat, role_map))
    with h5py.File(h5, "r+") as f:
        ds = f["trials/trial_000001/command"]
        data = ds[()]
        data[17] = np.nan
        ds[...] = data
    with pytest.raises(LogFormatError, match=r"bad\.h5', trial 1, field 'command'.*nan at sample 17"):
        load_log(h5)


def test_bad_value_in_mat_names_file_and_field(tmp_path: Path, record, role_map: Path) -> None:
    rec = dict(record)
    rec["qm"] = rec["qm"].copy()
    rec["qm"][4321] = np.inf
    bad = _write_mat(tmp_path / "bad.mat", rec)
    with pytest.raises(LogFormatError, match=r"bad\.mat'.*field 'measured_output'.*inf at sample 4321"):
        load_log(bad, role_map)


# ----------------------------------------------------------------- the known_input role

def test_role_schema(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match=r"channels\.pulses'\.unit.*unit mismatch.*'known_input'.*'V'"):
        parse_map(MAP.format(fmt="mat", extra=ROLE.replace('"V"', '"N"'), constants="", **{k: k for k in GAINS}))
    with pytest.raises(LogFormatError, match=r"channels\.pulses'\.role.*'offset'.*expected one of"):
        parse_map(MAP.format(fmt="mat", extra=ROLE.replace("known_input", "offset"), constants="",
                             **{k: k for k in GAINS}))
    text = MAP.format(fmt="mat", extra="", constants="", **{k: k for k in GAINS}).replace(
        'expr = "vir"\nunit = "V"', 'expr = "vir"\nunit = "V"\nrole = "known_input"')
    with pytest.raises(LogFormatError, match=r"channels\.command\.role.*required channel"):
        parse_map(text)


def test_role_is_a_channel_of_the_campaign(mat: Path, role_map: Path, record) -> None:
    c = load_log(mat, role_map)
    assert c.channels_with_role("known_input") == ("pulses",)
    np.testing.assert_array_equal(c.trial(0).channels["pulses"], record["pulses"][:P])
    attrs = {**dict(c.attrs), "channel_roles": {"missing": "known_input"}}
    with pytest.raises(LogFormatError, match=r"field 'attrs\.channel_roles'.*'missing'.*not an extra channel"):
        logformat.CampaignLog(ts=c.ts, units=c.units, command_limits=c.command_limits, controller=c.controller,
                              architecture=c.architecture, trials=c.trials, attrs=attrs)


def _rel(res, key: str) -> float:
    return abs(getattr(res, key) - TRUE[key]) / abs(TRUE[key])


def test_known_input_role_recovers_the_truth(tmp_path: Path, mat: Path, role_map: Path) -> None:
    """Role: exact parameters and replay. As a disturbance: counted twice, biased. Unmapped: replay misses it."""
    opts = IdentificationOptions(force_alignment="zoh")     # removes the half-sample bias (docs/identification.md)
    good = identify(load_log(mat, role_map), opts)
    assert good.known_inputs == ("pulses",) and good.disturbances == ()
    for key in ("M_kg", "Fv_Ns_per_m", "Fc_N"):
        assert _rel(good, key) < 2e-3, key                   # measured 0.06 %, 0.04 %, 0.05 %
    assert abs(good.offset_N - TRUE["offset_N"]) < 0.05      # measured 0.003 N
    assert good.error_trace_fit_rel < 1e-3                   # measured 3e-5

    double = identify(load_log(mat, _write_map(tmp_path / "dist.toml", AS_DISTURBANCE)), opts)
    assert double.disturbances == ("disturbance",)
    assert _rel(double, "M_kg") > 0.1 and _rel(double, "Fv_Ns_per_m") > 0.1   # measured -20 %, +26 %
    assert double.offset_N - TRUE["offset_N"] > 10.0                          # measured +27 N
    assert double.idim_rel_err > 50 * good.idim_rel_err

    blind = identify(load_log(mat, _write_map(tmp_path / "none.toml", "")), opts)
    assert blind.known_inputs == ()
    assert blind.error_trace_fit_rel > 30 * good.error_trace_fit_rel           # measured 0.033 vs 3e-5


def test_known_input_cannot_also_be_a_disturbance(tmp_path: Path, mat: Path) -> None:
    m = _write_map(tmp_path / "both.toml", ROLE.replace("channels.pulses", "channels.disturbance"))
    with pytest.raises(SignalError, match="'disturbance' has role 'known_input'.*counted twice"):
        identify(load_log(m.parent / "run.mat", m))


# ----------------------------------------------------------------- unused / unmapped reporting

def test_unmapped_variable_and_unused_constant_are_reported(tmp_path: Path, record, capsys) -> None:
    mat = _write_mat(tmp_path / "extra.mat", record, temperature=np.full((N, 1), 21.5))
    m = _write_map(tmp_path / "plain.toml", "", constants="[constants]\nunused_gain = 2.0")
    c = load_log(mat, m)
    assert c.attrs["unmapped_variables"] == ["pulses", "temperature"]
    w = "\n".join(c.import_warnings)
    assert "variable 'pulses' is named by no map entry" in w and "'temperature'" in w
    assert "constant 'unused_gain'" in w
    assert cli.main(["log", "validate", str(mat), "--map", str(m)]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("ok ") and "4 trials" in out and f"{N} samples" in out and "pulses" not in out
    assert "warning:" in err and "'pulses'" in err and "'unused_gain'" in err
    full = load_log(mat, _write_map(tmp_path / "full.toml", ROLE))
    assert full.attrs["unmapped_variables"] == ["temperature"]


def test_identify_reports_unused_channels(mat: Path, tmp_path: Path) -> None:
    extra = '[channels.force]\nexpr = "gtau*vir"\nunit = "N"\n' + ROLE
    res = identify(load_log(mat, _write_map(tmp_path / "f.toml", extra)))
    assert len(res.warnings) == 1 and "'force'" in res.warnings[0]


# ----------------------------------------------------------------- CLI

def test_cli_convert_and_validate(tmp_path: Path, mat: Path, role_map: Path, capsys) -> None:
    out = tmp_path / "run.h5"
    assert cli.main(["log", "convert", str(mat), "--map", str(role_map), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 trials" in text and "pulses[V](known_input)" in text and "partial trials left out: [3]" in text
    assert load_log(out) == load_log(mat, role_map)
    assert cli.main(["log", "convert", str(mat), "--map", str(role_map), "--out", str(out), "--trials", "1,3",
                     "--include-partial"]) == 0
    capsys.readouterr()
    assert read_campaign(out).trial_indices == (1, 3)
    assert cli.main(["log", "validate", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert "\n" not in line and "2 trials" in line and f"{P + N - 3 * P} samples" in line and "command[V]" in line


def test_cli_convert_refuses_its_input_and_reports_errors(tmp_path: Path, mat: Path, role_map: Path,
                                                          capsys) -> None:
    h5 = write_campaign(tmp_path / "a.h5", load_log(mat, role_map))
    before = h5.read_bytes()
    assert cli.main(["log", "convert", str(h5), "--out", str(tmp_path / "." / "a.h5")]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert h5.read_bytes() == before
    assert cli.main(["log", "convert", str(mat), "--map", str(role_map), "--out", str(tmp_path / "b.h5"),
                     "--trials", "3"]) == 2
    err = capsys.readouterr().err
    assert "trial 3, field 'complete'" in err and "--include-partial" in err
    assert not (tmp_path / "b.h5").exists()


def test_cli_convert_is_atomic(tmp_path: Path, mat: Path, role_map: Path, monkeypatch) -> None:
    """A failure while writing leaves the previous output byte for byte, and no temporary file."""
    out = tmp_path / "run.h5"
    write_campaign(out, load_log(mat, role_map, trials="0"))
    before = out.read_bytes()
    calls = {"n": 0}
    real = h5py.Group.create_dataset

    def failing(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full (simulated)")
        return real(self, *a, **k)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(OSError, match="simulated"):
        cli.main(["log", "convert", str(mat), "--map", str(role_map), "--out", str(out)])
    assert calls["n"] == 3
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["run.h5", mat.name, role_map.name])


def test_write_fsyncs_before_replace(tmp_path: Path, mat: Path, role_map: Path, monkeypatch) -> None:
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(_hdf5.os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(_hdf5.os, "replace", lambda a, b: (events.append("replace"), real_replace(a, b))[1])
    write_campaign(tmp_path / "x.h5", load_log(mat, role_map))
    assert events[:2] == ["fsync", "replace"]


def test_identify_validate_without_map_names_the_flag(tmp_path: Path, mat: Path, role_map: Path, capsys) -> None:
    h5 = write_campaign(tmp_path / "a.h5", load_log(mat, role_map))
    assert cli.main(["identify", str(h5), "--validate", str(mat)]) == 2
    err = capsys.readouterr().err
    assert "--validate-map" in err and "run.mat" in err
    assert cli.main(["identify", str(mat)]) == 2
    assert "--map" in capsys.readouterr().err


# ----------------------------------------------------------------- measured EMPS pulses run

@pytest.mark.skipif(not EMPS_PULSES.is_file(), reason=f"EMPS pulses record not found at {EMPS_PULSES} "
                    "(set NNILC_OPT_DATA_DIR)")
def test_emps_pulses_run_with_known_input_role() -> None:
    """DATA_EMPS_PULSES.mat: the pulses inside vir as a known input vs the plain run's model.

    Plain run (DATA_EMPS.mat, docs/identification.md): M 95.06 kg, Fv 203.3 N s/m, Fc 20.40 N, offset -3.12 N.
    Measured here: role -> 94.02, 210.5, 20.94, -3.25, IDIM error 5.57 %, error-trace fit 0.29 %;
    pulses as a disturbance -> 90.06, 263.0, 16.3, +84.7, IDIM error 65.4 %; unmapped -> error-trace 15.8 %.
    """
    maps = REPO / "examples"
    role = identify(load_log(EMPS_PULSES, maps / "emps_pulses_map.toml"))
    assert role.known_inputs == ("pulses",)
    assert abs(role.M_kg - 95.06) / 95.06 < 0.02          # measured -1.1 %
    assert abs(role.Fv_Ns_per_m - 203.3) / 203.3 < 0.05   # measured +3.6 % (flexibility excited, see docs)
    assert abs(role.Fc_N - 20.40) / 20.40 < 0.05          # measured +2.7 %
    assert abs(role.offset_N - (-3.12)) < 0.5             # measured -3.25 N
    assert role.idim_rel_err < 0.07                       # measured 5.57 %
    assert role.error_trace_fit_rel < 0.01                # measured 0.29 %
    blind_c = load_log(EMPS_PULSES, maps / "emps_map.toml")
    assert blind_c.attrs["unmapped_variables"] == ["pulses_N"]
    blind = identify(blind_c)
    assert blind.error_trace_fit_rel > 10 * role.error_trace_fit_rel   # measured 15.8 %
