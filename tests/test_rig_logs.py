"""Campaign logs: lossless round trips, validation errors, MAP imports, and a corruption fuzz.

Every validation error is a LogFormatError whose message names the file, the
trial and the field; the fuzz asserts that a damaged file either reads back
identical to the original or raises LogFormatError, never anything else.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from nnilc_opt.errors import LogFormatError
from nnilc_opt.io import (
    FORMAT_VERSION,
    CampaignLog,
    TrialLog,
    content_digest,
    export_csv,
    import_csv,
    import_mat,
    read_campaign,
    write_campaign,
)
from nnilc_opt.io.mapfile import detect_period, parse_expression, parse_map

TS = 1e-3
UNITS = {"time": "s", "reference": "mm", "measured_output": "mm", "command": "V",
         "learned_signal": "V", "disturbance": "N", "temperature": "degC"}


def make_campaign(seed: int = 0, n: int = 200) -> CampaignLog:
    """Three trials with two extra channels; trial 0 stores measured time, trial 2 is partial."""
    rng = np.random.default_rng(seed)
    trials = []
    for j, length in enumerate((n, n, n - 37)):
        ch = {
            "reference": np.sin(np.arange(length) * 0.05) * 12.5,
            "measured_output": rng.standard_normal(length),
            "command": np.clip(rng.standard_normal(length) * 3.0, -10.0, 10.0),
            "learned_signal": rng.standard_normal(length) * 1e-3,
            "disturbance": rng.standard_normal(length) * 1e300,
            "temperature": 20.0 + rng.standard_normal(length),
        }
        # Values whose bits a sloppy writer would lose.
        ch["measured_output"][:4] = [-0.0, 5e-324, np.nextafter(1.0, 2.0), -1.7976931348623157e308]
        time = (j * n + np.arange(length)) * TS + rng.uniform(-1e-8, 1e-8, length) if j == 0 else None
        trials.append(TrialLog(
            index=j, channels=ch, reference_id="sine", complete=j < 2, time=time,
            t0=None if j == 0 else j * n * TS, timestamp=f"2024-05-0{j + 1}T12:00:00+00:00",
            attrs={"operator": "unit test", "j": j, "gains": [1.0, 0.1]},
        ))
    return CampaignLog(
        ts=TS, units=UNITS, command_limits=(-10.0, 10.0),
        controller={"type": "emps_cascade_pd", "kp": 160.18, "kv": 243.45, "gtau": 35.15},
        architecture="parallel", trials=tuple(trials), name="synthetic", source="simulator",
        created="2024-05-01T11:59:00+00:00", attrs={"note": "round trip", "nested": {"a": [1, 2, 3]}},
    )


def where(path: Path | str, trial: object, fld: str) -> str:
    return re.escape(f"file {str(path)!r}, trial {trial}, field {fld!r}")


@pytest.fixture()
def campaign() -> CampaignLog:
    return make_campaign()


@pytest.fixture()
def h5file(tmp_path: Path, campaign: CampaignLog) -> Path:
    return write_campaign(tmp_path / "campaign.h5", campaign)


def assert_bit_identical(a: CampaignLog, b: CampaignLog) -> None:
    assert a.header() == b.header()
    assert len(a.trials) == len(b.trials)
    for ta, tb in zip(a.trials, b.trials):
        assert list(ta.channels) == list(tb.channels)
        for k in ta.channels:
            assert ta.channels[k].dtype == tb.channels[k].dtype == np.float64
            assert ta.channels[k].tobytes() == tb.channels[k].tobytes(), k
            assert np.array_equal(ta.channels[k], tb.channels[k])
        assert (ta.time is None) == (tb.time is None)
        if ta.time is not None:
            assert ta.time.tobytes() == tb.time.tobytes()
        assert (ta.index, ta.reference_id, ta.complete, ta.t0, ta.timestamp, dict(ta.attrs)) == (
            tb.index, tb.reference_id, tb.complete, tb.t0, tb.timestamp, dict(tb.attrs))
    assert a == b


# --------------------------------------------------------------------- round trips

def test_hdf5_round_trip_is_bit_exact(h5file: Path, campaign: CampaignLog) -> None:
    back = read_campaign(h5file)
    assert_bit_identical(campaign, back)
    assert content_digest(back) == content_digest(campaign)
    assert back.channel_names == ("reference", "measured_output", "command", "learned_signal",
                                  "disturbance", "temperature")
    assert back.trials[2].complete is False
    assert back.trials[0].time is not None and back.trials[1].time is None


def test_write_read_write_gives_same_content(tmp_path: Path, h5file: Path) -> None:
    again = write_campaign(tmp_path / "again.h5", read_campaign(h5file))
    assert read_campaign(again) == read_campaign(h5file)


@pytest.mark.parametrize("target", ["all.csv", "per_trial"])
def test_csv_round_trip_is_bit_exact(tmp_path: Path, campaign: CampaignLog, target: str) -> None:
    files = export_csv(campaign, tmp_path / target)
    assert len(files) == (1 if target.endswith(".csv") else 3)
    assert_bit_identical(campaign, import_csv(tmp_path / target))


def test_csv_header_names_units(tmp_path: Path, campaign: CampaignLog) -> None:
    (f,) = export_csv(campaign, tmp_path / "c.csv")
    lines = f.read_text().splitlines()
    assert lines[0] == f"# nnilc-rig-csv {FORMAT_VERSION}"
    assert lines[1] == f"# content_sha256 {content_digest(campaign)}"
    assert "reference[mm]" in lines[6] and "disturbance[N]" in lines[6]


def test_csv_edit_or_missing_file_is_detected(tmp_path: Path, campaign: CampaignLog) -> None:
    (f,) = export_csv(campaign, tmp_path / "c.csv")
    lines = f.read_text().splitlines()
    lines[20] = lines[20].rsplit(",", 1)[0] + ",19.5"      # one temperature sample
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError, match=where(f, "n/a", "content_sha256")):
        import_csv(f)
    files = export_csv(campaign, tmp_path / "dir")
    files[1].unlink()
    with pytest.raises(LogFormatError, match=where(tmp_path / "dir", "n/a", "n_trials")):
        import_csv(tmp_path / "dir")


def test_select_keeps_trials_and_metadata(campaign: CampaignLog) -> None:
    sub = campaign.select([2, 0])
    assert sub.trial_indices == (0, 2)
    assert sub.trials[0] == campaign.trials[0]
    assert sub.controller == campaign.controller


def test_in_memory_arrays_are_read_only_copies(campaign: CampaignLog) -> None:
    with pytest.raises(ValueError):
        campaign.trials[0].channels["command"][0] = 1.0
    src = np.zeros(5)
    tr = TrialLog(index=0, channels={k: src for k in ("reference", "measured_output", "command",
                                                       "learned_signal")}, reference_id="r")
    src[0] = 1.0
    assert tr.channels["reference"][0] == 0.0


# --------------------------------------------------------------------- validation of files

def _edit(path: Path, fn) -> None:
    with h5py.File(path, "r+") as f:
        fn(f)


def _replace_dataset(g, name: str, data: np.ndarray, unit: str | None = None) -> None:
    unit = g[name].attrs["unit"] if unit is None else unit
    del g[name]
    ds = g.create_dataset(name, data=data)
    ds.attrs["unit"] = unit


T1 = "trials/trial_000001"
T0 = "trials/trial_000000"


def test_missing_channel(h5file: Path) -> None:
    _edit(h5file, lambda f: f[T1].__delitem__("command"))
    with pytest.raises(LogFormatError, match=where(h5file, 1, "command") + ".*missing channel"):
        read_campaign(h5file)


def test_length_mismatch(h5file: Path) -> None:
    _edit(h5file, lambda f: _replace_dataset(f[T1], "command", np.zeros(150)))
    with pytest.raises(LogFormatError, match=where(h5file, 1, "command") + ".*length mismatch"):
        read_campaign(h5file)


def test_time_length_mismatch(h5file: Path) -> None:
    _edit(h5file, lambda f: _replace_dataset(f[T0], "time", np.arange(199) * TS))
    with pytest.raises(LogFormatError, match=where(h5file, 0, "time") + ".*length mismatch"):
        read_campaign(h5file)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf(h5file: Path, bad: float) -> None:
    def fn(f):
        x = f[T1]["measured_output"][()]
        x[17] = bad
        _replace_dataset(f[T1], "measured_output", x)

    _edit(h5file, fn)
    with pytest.raises(LogFormatError, match=where(h5file, 1, "measured_output") + ".*sample 17.*finite"):
        read_campaign(h5file)


def test_non_monotonic_time(h5file: Path) -> None:
    def fn(f):
        t = f[T0]["time"][()]
        t[5] = t[3]
        _replace_dataset(f[T0], "time", t)

    _edit(h5file, fn)
    with pytest.raises(LogFormatError, match=where(h5file, 0, "time") + ".*non-monotonic"):
        read_campaign(h5file)


def test_non_uniform_time(h5file: Path) -> None:
    def fn(f):
        t = f[T0]["time"][()]
        t[100:] += 0.5 * TS  # a half-sample hiccup: increasing, but not uniform
        _replace_dataset(f[T0], "time", t)

    _edit(h5file, fn)
    with pytest.raises(LogFormatError, match=where(h5file, 0, "time") + ".*non-uniform.*step 100"):
        read_campaign(h5file)


def test_dataset_unit_differs_from_metadata(h5file: Path) -> None:
    _edit(h5file, lambda f: f[T1]["reference"].attrs.__setitem__("unit", "m"))
    with pytest.raises(LogFormatError, match=where(h5file, 1, "reference") + ".*unit mismatch.*'m'.*'mm'"):
        read_campaign(h5file)


def test_metadata_unit_wrong_for_role(h5file: Path) -> None:
    def fn(f):
        units = json.loads(f.attrs["units"])
        units["command"] = "mV"
        f.attrs["units"] = json.dumps(units)
        for g in f["trials"].values():
            g["command"].attrs["unit"] = "mV"

    _edit(h5file, fn)
    with pytest.raises(LogFormatError, match=where(h5file, "n/a", "command") + ".*unit mismatch.*expected 'V'"):
        read_campaign(h5file)


def test_learned_signal_unit_must_match_architecture(campaign: CampaignLog) -> None:
    with pytest.raises(LogFormatError, match=re.escape("field 'learned_signal'") + ".*'mm' for the 'serial'"):
        CampaignLog(ts=TS, units=UNITS, command_limits=(-10, 10), controller={}, architecture="serial",
                    trials=campaign.trials)


def test_truncated_file(h5file: Path) -> None:
    data = h5file.read_bytes()
    h5file.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogFormatError, match=where(h5file, "n/a", "<file>") + ".*truncated or corrupt"):
        read_campaign(h5file)


def test_corrupt_superblock(h5file: Path) -> None:
    data = bytearray(h5file.read_bytes())
    data[0:8] = b"NOTHDF5!"
    h5file.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match=where(h5file, "n/a", "<file>") + ".*cannot be opened"):
        read_campaign(h5file)


def test_not_a_file(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match=where(tmp_path / "nope.h5", "n/a", "<file>")):
        read_campaign(tmp_path / "nope.h5")


def test_wrong_format_version(h5file: Path) -> None:
    _edit(h5file, lambda f: f.attrs.__setitem__("format_version", "2.0"))
    with pytest.raises(LogFormatError, match=where(h5file, "n/a", "format_version") + ".*'2.0'.*expected '1.0'"):
        read_campaign(h5file)


def test_missing_format_version(h5file: Path) -> None:
    _edit(h5file, lambda f: f.attrs.__delitem__("format_version"))
    with pytest.raises(LogFormatError, match=where(h5file, "n/a", "format_version") + ".*missing"):
        read_campaign(h5file)


def test_deleted_trial_is_not_a_silent_partial_read(h5file: Path) -> None:
    _edit(h5file, lambda f: f["trials"].__delitem__("trial_000002"))
    with pytest.raises(LogFormatError, match=where(h5file, "n/a", "n_trials") + ".*holds 2 trial groups"):
        read_campaign(h5file)


def test_edited_value_fails_checksum(h5file: Path) -> None:
    def fn(f):
        x = f[T1]["command"][()]
        x[3] += 1e-9
        _replace_dataset(f[T1], "command", x)

    _edit(h5file, fn)
    with pytest.raises(LogFormatError, match=where(h5file, "n/a", "content_sha256") + ".*does not match"):
        read_campaign(h5file)


def test_unexpected_member_is_refused(h5file: Path) -> None:
    _edit(h5file, lambda f: f.create_dataset("stray", data=np.zeros(3)))
    with pytest.raises(LogFormatError, match=where(h5file, "n/a", "stray")):
        read_campaign(h5file)


def test_command_outside_limits(campaign: CampaignLog) -> None:
    tr = campaign.trials[1]
    ch = dict(tr.channels)
    ch["command"] = ch["command"].copy()
    ch["command"][9] = 10.5
    bad = TrialLog(index=1, channels=ch, reference_id="sine", t0=tr.t0)
    with pytest.raises(LogFormatError, match=where("<in-memory>", 1, "command") + ".*outside command_limits"):
        CampaignLog(ts=TS, units=UNITS, command_limits=(-10, 10), controller={}, architecture="parallel",
                    trials=(campaign.trials[0], bad))


def test_in_memory_errors_name_trial_and_field() -> None:
    ch = {k: np.zeros(10) for k in ("reference", "measured_output", "command", "learned_signal")}
    ch["command"] = ch["command"].copy()
    ch["command"][2] = np.nan
    with pytest.raises(LogFormatError, match=where("<in-memory>", 4, "command") + ".*nan at sample 2"):
        TrialLog(index=4, channels=ch, reference_id="r")
    del ch["learned_signal"]
    with pytest.raises(LogFormatError, match=where("<in-memory>", 4, "learned_signal") + ".*missing channel"):
        TrialLog(index=4, channels=ch, reference_id="r")


# --------------------------------------------------------------------- MAP imports

MAP = """
map_version = "1.0"
format = "mat"
architecture = "parallel"
reference_id = "bb"

[sampling]
ts = 0.001
time = { expr = "t", unit = "s" }

[channels.reference]
expr = "qg"
from_unit = "m"
unit = "mm"
scale = 1000.0

[channels.measured_output]
expr = "qm"
from_unit = "m"
unit = "mm"

[channels.command]
expr = "vir"
unit = "V"

[channels.learned_signal]
expr = "0"
unit = "V"

[channels.force]
expr = "gtau*vir"
unit = "N"

[limits]
command = [-10.0, 10.0]

[controller]
type = "emps_cascade_pd"

[controller.parameters]
kp = "kp"
kv = "kv"
gtau = "gtau"

[trials]
{split}
"""


def _record(period: int = 300, n_periods: float = 3.5, seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = int(period * n_periods)
    k = np.arange(n)
    qg = 0.1 * np.sin(2 * np.pi * (k % period) / period) ** 3
    qm = qg + 1e-4 * rng.standard_normal(n)
    vir = rng.uniform(-4, 4, n)
    t = (k * 1e-3).astype(np.float32).astype(np.float64)  # single-precision clock jitter, like EMPS
    return {"t": t[:, None], "qg": qg[:, None], "qm": qm[:, None], "vir": vir[:, None],
            "kp": np.array([[160.18]]), "kv": np.array([[243.45]]), "gtau": np.array([[35.15]])}


def _mat(tmp_path: Path, rec: dict, split: str = 'split = "auto"') -> tuple[Path, Path]:
    mat = tmp_path / "rec.mat"
    scipy.io.savemat(mat, rec)
    mp = tmp_path / "rec_map.toml"
    mp.write_text(MAP.replace("{split}", split))
    return mat, mp


def test_import_mat_detects_period_and_flags_partial(tmp_path: Path) -> None:
    rec = _record()
    mat, mp = _mat(tmp_path, rec)
    c = import_mat(mat, map=mp)
    assert [tr.n_samples for tr in c.trials] == [300, 300, 300, 150]
    assert [tr.complete for tr in c.trials] == [True, True, True, False]
    assert c.attrs["split"] == {"method": "auto", "trial_length": 300, "n_complete": 3,
                                "partial_samples": 150, "record_samples": 1050}
    assert {tr.reference_id for tr in c.trials} == {"bb"}
    whole = np.concatenate([tr.channels["measured_output"] for tr in c.trials])
    assert np.array_equal(whole, rec["qm"].ravel() * 1000.0)      # nothing dropped or resampled
    force = np.concatenate([tr.channels["force"] for tr in c.trials])
    assert np.array_equal(force, 35.15 * rec["vir"].ravel())
    assert c.controller["kp"] == 160.18 and c.controller["gtau"] == 35.15
    assert c.units["force"] == "N" and c.position_unit == "mm"
    assert np.array_equal(c.trials[1].time, rec["t"].ravel()[300:600])
    # The imported campaign is an ordinary log: lossless through HDF5.
    assert read_campaign(write_campaign(tmp_path / "rec.h5", c)) == c


def test_import_mat_fixed_trial_length(tmp_path: Path) -> None:
    mat, mp = _mat(tmp_path, _record(), split="trial_length = 500")
    c = import_mat(mat, map=mp)
    assert [tr.n_samples for tr in c.trials] == [500, 500, 50]
    assert [tr.complete for tr in c.trials] == [True, True, False]
    # 500 is not the reference period: the trials track different references.
    assert len({tr.reference_id for tr in c.trials}) == 3


def test_import_mat_without_period_refuses_auto_split(tmp_path: Path) -> None:
    rec = _record()
    rec["qg"] = np.linspace(0, 1, rec["qg"].size)[:, None]
    mat, mp = _mat(tmp_path, rec)
    with pytest.raises(LogFormatError, match=where(mat, "n/a", "reference") + ".*does not repeat"):
        import_mat(mat, map=mp)


def test_import_mat_length_mismatch(tmp_path: Path) -> None:
    rec = _record()
    rec["vir"] = rec["vir"][:-3]
    mat, mp = _mat(tmp_path, rec)
    with pytest.raises(LogFormatError, match=where(mat, "n/a", "command") + ".*length mismatch"):
        import_mat(mat, map=mp)


def test_import_mat_non_uniform_time(tmp_path: Path) -> None:
    rec = _record()
    rec["t"] = rec["t"].copy()
    rec["t"][400:] += 1e-3  # a dropped sample
    mat, mp = _mat(tmp_path, rec)
    with pytest.raises(LogFormatError, match=where(mat, "n/a", "time") + ".*non-uniform.*step 400"):
        import_mat(mat, map=mp)


def test_import_mat_nan(tmp_path: Path) -> None:
    rec = _record()
    rec["qm"] = rec["qm"].copy()
    rec["qm"][77] = np.nan
    mat, mp = _mat(tmp_path, rec)
    with pytest.raises(LogFormatError, match=where(mat, "n/a", "measured_output") + ".*sample 77"):
        import_mat(mat, map=mp)


def test_map_unit_mismatch(tmp_path: Path) -> None:
    mat, mp = _mat(tmp_path, _record())
    mp.write_text(mp.read_text().replace("scale = 1000.0", "scale = 100.0"))
    with pytest.raises(LogFormatError, match=r"channels\.reference.*unit mismatch.*expected scale 1000"):
        import_mat(mat, map=mp)


def test_truncated_mat(tmp_path: Path) -> None:
    mat, mp = _mat(tmp_path, _record())
    mat.write_bytes(mat.read_bytes()[:500])
    with pytest.raises(LogFormatError, match=where(mat, "n/a", "<file>")):
        import_mat(mat, map=mp)


def test_foreign_csv_with_map(tmp_path: Path) -> None:
    rec = _record(n_periods=2)
    n = rec["qg"].size
    csv_path = tmp_path / "rig.csv"
    rows = ["# exported by a rig program", "t[s],qg[m],qm[m],vir[V]"]
    rows += [",".join(repr(float(rec[v][k, 0])) for v in ("t", "qg", "qm", "vir")) for k in range(n)]
    csv_path.write_text("\n".join(rows) + "\n")
    text = MAP.replace('format = "mat"', 'format = "csv"').replace("{split}", 'split = "auto"')
    text = text.replace("[controller.parameters]", "[constants]\nkp = 160.18\nkv = 243.45\ngtau = 35.15\n\n"
                        "[controller.parameters]")
    spec = parse_map(text)
    c = import_csv(csv_path, map=spec)
    assert [tr.n_samples for tr in c.trials] == [300, 300]
    assert np.array_equal(c.trials[1].channels["reference"], rec["qg"].ravel()[300:] * 1000.0)
    # A column unit that contradicts the map is a unit mismatch.
    csv_path.write_text(csv_path.read_text().replace("qm[m]", "qm[mm]"))
    with pytest.raises(LogFormatError, match=where(csv_path, "n/a", "measured_output") + ".*unit mismatch"):
        import_csv(csv_path, map=spec)


def test_emps_example_map_parses() -> None:
    spec = parse_map((Path(__file__).parents[1] / "examples" / "emps_map.toml").read_text())
    assert spec.trial_split == "auto"
    assert spec.channels["measured_output"].scale == 1000.0
    assert spec.channels["force"].expr.names == ("gtau", "vir")
    assert spec.command_limits == (-10.0, 10.0)


# --------------------------------------------------------------------- expressions and periods

@pytest.mark.parametrize("text", ["__import__('os').system('true')", "qm + 1", "qm**2", "f(qm)",
                                  "qm.real", "2*", "", "1e999*qm", "a[0]", "qm/2", "-qm"])
def test_expressions_are_parsed_not_evaluated(text: str) -> None:
    with pytest.raises(LogFormatError, match="where"):
        parse_expression(text, where="where")


def test_expression_product() -> None:
    e = parse_expression("2*gtau*-1.5e-1*vir", where="w")
    assert e.coefficient == pytest.approx(-0.3) and e.names == ("gtau", "vir")
    out = e.evaluate({"gtau": np.array([[10.0]]), "vir": np.arange(3.0)}, where="w")
    assert np.allclose(out, -3.0 * np.arange(3.0))
    with pytest.raises(LogFormatError, match="'missing'"):
        parse_expression("missing*vir", where="w").evaluate({"vir": np.ones(2)}, where="w")


def test_detect_period() -> None:
    k = np.arange(1000)
    base = np.cos(2 * np.pi * k / 137) + 0.3 * np.sin(2 * np.pi * k / 137 * 3)
    assert detect_period(base) == 137
    assert detect_period(base + 1e-12 * np.sin(k)) == 137      # rounding-level differences
    assert detect_period(base + 1e-6 * np.sin(k)) is None      # real differences
    assert detect_period(np.ones(100)) is None                  # constant: no period
    assert detect_period(np.random.default_rng(0).standard_normal(500)) is None


# --------------------------------------------------------------------- fuzz

def _mutate_h5(path: Path, rng: np.random.Generator) -> None:
    with h5py.File(path, "r+") as f:
        objs = [f, f["trials"]] + [g for g in f["trials"].values()] + [
            ds for g in f["trials"].values() for ds in g.values()]
        obj = objs[rng.integers(len(objs))]
        op = rng.integers(6)
        keys = list(obj.attrs)
        if op == 0 and keys:
            del obj.attrs[keys[rng.integers(len(keys))]]
        elif op == 1 and keys:
            choices = [np.float64(rng.standard_normal()), np.int64(rng.integers(-5, 5)), "x", np.bool_(True),
                       np.zeros(2), "1.0", "{}", "[]"]
            obj.attrs[keys[rng.integers(len(keys))]] = choices[rng.integers(len(choices))]
        elif op == 2 and isinstance(obj, h5py.Dataset):
            x = obj[()]
            x[rng.integers(x.size)] = [np.nan, 0.0, 1e10, -1.0][rng.integers(4)]
            obj[...] = x
        elif op == 3 and isinstance(obj, h5py.Group) and len(obj):
            del obj[list(obj)[rng.integers(len(obj))]]
        elif op == 4 and isinstance(obj, h5py.Dataset):
            parent, name, unit = obj.parent, obj.name.rsplit("/", 1)[1], obj.attrs.get("unit", "mm")
            data = obj[()]
            del parent[name]
            with np.errstate(over="ignore"):
                new = [data[:-1], data.astype(np.float32), data[:, None], np.r_[data, 0.0]][rng.integers(4)]
            parent.create_dataset(name, data=new).attrs["unit"] = unit
        else:
            obj.attrs["extra"] = "added"


def test_fuzz_corruption_never_yields_wrong_data(tmp_path: Path) -> None:
    original = make_campaign(seed=3, n=48)
    good = write_campaign(tmp_path / "good.h5", original)
    blob = good.read_bytes()
    rng = np.random.default_rng(20240501)
    outcomes = {"identical": 0, "error": 0}
    for case in range(200):
        victim = tmp_path / f"case_{case}.h5"
        kind = case % 4
        if kind == 0:                                   # flip 1-4 bits
            b = bytearray(blob)
            for _ in range(rng.integers(1, 5)):
                b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))
            victim.write_bytes(bytes(b))
        elif kind == 1:                                 # overwrite a byte
            b = bytearray(blob)
            b[rng.integers(len(b))] = int(rng.integers(256))
            victim.write_bytes(bytes(b))
        elif kind == 2:                                 # truncate
            victim.write_bytes(blob[: int(rng.integers(len(blob)))])
        else:                                           # structured edit through h5py
            shutil.copyfile(good, victim)
            _mutate_h5(victim, rng)
        try:
            back = read_campaign(victim)
        except LogFormatError as exc:
            assert str(victim) in str(exc) and ", trial " in str(exc) and ", field " in str(exc)
            outcomes["error"] += 1
        else:
            assert back == original, f"case {case}: a damaged file was read as different data"
            outcomes["identical"] += 1
        victim.unlink()
    assert outcomes["error"] >= 120, outcomes
