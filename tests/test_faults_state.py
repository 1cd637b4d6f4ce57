"""Fault cases of issue 27 (state files, streamed trials, resume, locks, strict JSON, messages).

Every refusal is exit status 2 with one line naming the file or field, and no input's bytes
change (SHA-256 of every file before and after). Crafted state and journal files carry a
recomputed SHA-256 line, so that only the allow-list of :mod:`nnilc_opt.statefile` stops them;
a marker file proves that nothing they name ran. Paths hold a non-ASCII component
(``prüfung``); the CLI cases in subprocesses run under ``LC_ALL=C`` and a UTF-8 locale.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.rigemu import EmulatedRig, two_trial_session

from nnilc_opt.cli import main
from nnilc_opt.statefile import SESSION_MAGIC

ROOT = Path(__file__).resolve().parents[1]

CFG = """name = "faults"
seed = 2
[rig]
preset = "voice-coil"
friction = "default"
[task]
reference = "smooth-sine:1:15"
duration_s = {dur}
trials = {trials}
[law]
type = "constrained-noilc"
"""


def _cfg_text(dur=0.5, trials=3, law=None):
    t = CFG.format(dur=dur, trials=trials)
    return t if law is None else t.replace('type = "constrained-noilc"', law)


# --------------------------------------------------------------------------- helpers
def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def snapshot(root: Path) -> dict:
    """SHA-256 of every file under ``root`` (lock files aside: they are not inputs)."""
    return {str(p.relative_to(root)): _digest(p) for p in sorted(root.rglob("*"))
            if p.is_file() and not p.name.endswith(".lock")}


def refused(capsys, argv, *needles, root: Path, marker: Path | None = None) -> str:
    """``main(argv)`` exits 2 with one line holding every needle; nothing under ``root`` changed."""
    before = snapshot(root)
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, (argv, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert snapshot(root) == before, "an input changed on a refusal"
    if marker is not None:
        assert not marker.exists(), "a crafted file ran code"
    return lines[0]


def read_payload(path: Path):
    raw = path.read_bytes()
    payload = raw[len(SESSION_MAGIC) + 65:]
    with np.load(io.BytesIO(payload), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = json.loads(arrays.pop("__meta__").tobytes().decode("utf-8"))
    return doc, arrays


def write_payload(path: Path, doc, arrays) -> None:
    """Write a state file whose SHA-256 line is right: only the content can stop it."""
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(doc).encode("utf-8"), dtype=np.uint8), **arrays)
    pl = buf.getvalue()
    path.write_bytes(SESSION_MAGIC + hashlib.sha256(pl).hexdigest().encode() + b"\n" + pl)


def craft(path: Path, mutate) -> None:
    doc, arrays = read_payload(path)
    mutate(doc, arrays)
    write_payload(path, doc, arrays)


def _env(locale: str) -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), LC_ALL=locale, LANG=locale, PYTHONIOENCODING="")


def _cli(argv, locale="C.UTF-8", timeout=120):
    return subprocess.run([sys.executable, "-m", "nnilc_opt.cli", *map(str, argv)], env=_env(locale),
                          capture_output=True, text=True, timeout=timeout)


# --------------------------------------------------------------------------- a session awaiting trial 1
@pytest.fixture(scope="module")
def base(tmp_path_factory):
    d = tmp_path_factory.mktemp("state") / "prüfung"
    d.mkdir()
    return two_trial_session(d, _cfg_text(trials=4))


def _copy(base: Path, tmp_path: Path) -> Path:
    d = tmp_path / "prüfung"
    shutil.copytree(base, d)
    return d


# --------------------------------------------------------------------------- S1: crafted state files
def _entry(name, fields):
    return {"__dataclass__": name, "fields": fields}


def MALICIOUS(marker: Path, victim: Path) -> dict:
    """Entries that the old import/getattr walk would have called with the file's arguments."""
    cmd = {"command": f"touch '{marker}'"}
    return {
        "atomic-os-system": _entry("nnilc_opt.atomic:os.system", cmd),
        "session-dotted-os-system": _entry("nnilc_opt.session:np.lib.npyio.os.system", cmd),
        "run-shutil-rmtree": _entry("nnilc_opt.run:shutil.rmtree", {"path": str(victim)}),
        "atomic-os-replace": _entry("nnilc_opt.atomic:os.replace", {"src": str(victim), "dst": str(marker)}),
        "reproduce-os-system": _entry("nnilc_opt.reproduce:os.system", cmd),
        "builtins-exec": _entry("builtins:exec", {"source": f"open({str(marker)!r}, 'w')"}),
        "os-system": _entry("os:system", cmd),
        "bare-system": _entry("system", cmd),
        "bare-dotted-path": _entry("os.system", cmd),
        "listed-module-unlisted-type": _entry("nnilc_opt.signals:Campaign", {"law": "x", "records": []}),
        "listed-type-attribute-walk": _entry("nnilc_opt.signals:Trial.__init__", cmd),
        "listed-type-subclass-walk": _entry("Trial.__class__", cmd),
        "name-not-a-string": _entry(["os", "system"], cmd),
        "unknown-field": _entry("QPResult", {"status": "optimal", "command": f"touch '{marker}'"}),
        "extra-key-beside-fields": {"__dataclass__": "Trial", "fields": {}, "__init__": "os.system"},
        "unknown-tag": {"__reduce__": ["os.system", [f"touch '{marker}'"]]},
        "float-as-code": {"__float__": "__import__('os').system('touch x')"},
        "array-not-in-payload": {"__array__": "../../etc/passwd"},
    }


def _plant_in_workspace(entry):
    def mutate(doc, arrays):
        doc["state"]["__dict__"]["workspace"]["__dict__"]["last_result"] = entry
    return mutate


def _plant_top(key, entry):
    def mutate(doc, arrays):
        doc["state"]["__dict__"][key] = entry
    return mutate


MALICIOUS_NAMES = sorted(MALICIOUS(Path("m"), Path("v")))


@pytest.mark.parametrize("name", MALICIOUS_NAMES)
def test_crafted_session_file_runs_nothing_and_fails_in_one_line(base, tmp_path, capsys, name):
    """``session next`` (and ``show``) on a session whose workspace names a callable: refused, naming the
    file and the entry; nothing ran (marker absent, the victim folder intact)."""
    d = _copy(base, tmp_path)
    marker, victim = tmp_path / "MARKER", tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("x")
    craft(d / "s.state", _plant_in_workspace(MALICIOUS(marker, victim)[name]))
    line = refused(capsys, ["session", "next", d / "rig.h5", "--session", d / "s.state", "--out", d / "o.csv"],
                   str(d / "s.state"), "entry state.workspace.last_result", root=d, marker=marker)
    assert line.startswith("nnilc-opt session: error: ")
    refused(capsys, ["session", "show", "--session", d / "s.state"], "entry state.workspace", root=d, marker=marker)
    assert (victim / "keep.txt").exists()


@pytest.mark.parametrize("name", ["atomic-os-system", "run-shutil-rmtree", "builtins-exec"])
def test_crafted_session_file_through_the_python_api(base, tmp_path, name):
    from nnilc_opt.session import SessionFileError, read_session_file
    from nnilc_opt.statefile import read_state_file

    d = _copy(base, tmp_path)
    marker, victim = tmp_path / "MARKER", tmp_path / "victim"
    victim.mkdir()
    craft(d / "s.state", _plant_top("u", MALICIOUS(marker, victim)[name]))
    before = snapshot(d)
    for fn in (lambda: read_state_file(d / "s.state", "session"), lambda: read_session_file(d / "s.state")):
        with pytest.raises(SessionFileError, match=r"prüfung/s\.state: entry state\.u: ") as ei:
            fn()
        assert "\n" not in str(ei.value)
    assert not marker.exists() and victim.is_dir() and snapshot(d) == before


def test_crafted_session_file_through_emulate_trial(base, tmp_path, capsys):
    d = _copy(base, tmp_path)
    marker = tmp_path / "MARKER"
    craft(d / "s.state", _plant_top("last", MALICIOUS(marker, tmp_path)["atomic-os-system"]))
    refused(capsys, ["session", "emulate-trial", "--session", d / "s.state", "--signal", d / "next.csv", "--log",
                     d / "rig.h5"], "entry state.last", root=d, marker=marker)


@pytest.mark.parametrize("locale", ["C", "C.UTF-8"])
def test_crafted_session_file_in_a_subprocess_under_each_locale(base, tmp_path, locale):
    d = _copy(base, tmp_path)
    marker = tmp_path / "MARKER"
    craft(d / "s.state", _plant_in_workspace(MALICIOUS(marker, tmp_path)["atomic-os-system"]))
    before = snapshot(d)
    p = _cli(["session", "show", "--session", d / "s.state"], locale)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "entry state.workspace.last_result" in lines[0] and "prüfung" in lines[0], p.stderr
    assert not marker.exists() and snapshot(d) == before


#: a session state of the wrong shape (checksum right): one line naming the field
STATE_SHAPE = {
    "j-not-an-integer": (lambda doc, a: doc["state"]["__dict__"].__setitem__("j", "abc"), "field 'j'"),
    "u-missing": (lambda doc, a: doc["state"]["__dict__"].pop("u"), "field 'u'"),
    "u-wrong-length": (lambda doc, a: a.__setitem__(doc["state"]["__dict__"]["u"]["__array__"], np.zeros(3)), "field 'u'"),
    "extra-field": (lambda doc, a: doc["state"]["__dict__"].__setitem__("__class__", 1), "field '__class__'"),
    "state-a-list": (lambda doc, a: doc.__setitem__("state", [1, 2]), "session state is list"),
    "workspace-replaces-the-law": (
        lambda doc, a: doc["state"]["__dict__"]["workspace"]["__dict__"].__setitem__("law", "os.system"),
        "field 'workspace.law'"),
    "workspace-replaces-a-built-object": (
        lambda doc, a: doc["state"]["__dict__"]["workspace"]["__dict__"].__setitem__("solver", 1.0),
        "field 'workspace.solver'"),
    "workspace-dunder": (
        lambda doc, a: doc["state"]["__dict__"]["workspace"]["__dict__"].__setitem__("__class__", 1),
        "field 'workspace.__class__'"),
    "kind-is-trial": (lambda doc, a: doc.__setitem__("kind", "trial"), "holds a 'trial' file"),
    "document-extra-key": (lambda doc, a: doc.__setitem__("code", "x"), "not a {kind, state} document"),
}


@pytest.mark.parametrize("name", sorted(STATE_SHAPE))
def test_session_state_of_the_wrong_shape_is_one_line(base, tmp_path, capsys, name):
    d = _copy(base, tmp_path)
    fn, needle = STATE_SHAPE[name]
    craft(d / "s.state", fn)
    refused(capsys, ["session", "next", d / "rig.h5", "--session", d / "s.state", "--out", d / "o.csv"], needle,
            "prüfung", root=d)


#: session meta files of the wrong shape (M1) and a configuration changed since init
META = {
    "empty-object": (lambda d, m: m.write_text("{}"), "field 'config'"),
    "a-list": (lambda d, m: m.write_text("[1, 2]"), "JSON list"),
    "N-not-a-number": (lambda d, m: m.write_text(json.dumps({**json.loads(m.read_text()), "N": "abc"})), "field 'N'"),
    "N-negative": (lambda d, m: m.write_text(json.dumps({**json.loads(m.read_text()), "N": -5})), "field 'N'"),
    "variant-a-number": (lambda d, m: m.write_text(json.dumps({**json.loads(m.read_text()), "variant": 3})),
                         "field 'variant'"),
    "not-json": (lambda d, m: m.write_text("{config"), "not JSON"),
    "not-utf8": (lambda d, m: m.write_bytes(b"\xff\xfe{}"), "not JSON"),
    "huge": (lambda d, m: m.write_bytes(b" " * (1 << 20) + b"{}"), "larger than"),
    "a-fifo": (lambda d, m: (m.unlink(), os.mkfifo(m)), "a regular file"),  # "not a regular file" (meta reader) or "is a FIFO (named pipe), expected ... (a regular file)" (the CLI's pre-check)
    "config-deleted": (lambda d, m: (d / "cfg.toml").unlink(), "field 'config'"),
    "config-edited": (lambda d, m: (d / "cfg.toml").write_text((d / "cfg.toml").read_text().replace("trials = 4", "trials = 9")),
                      "field 'config_sha256'"),
}


@pytest.mark.parametrize("name", sorted(META))
def test_session_meta_of_the_wrong_shape_is_one_line(base, tmp_path, capsys, name):
    d = _copy(base, tmp_path)
    fn, needle = META[name]
    fn(d, d / "s.state.meta.json")
    refused(capsys, ["session", "next", d / "rig.h5", "--session", d / "s.state", "--out", d / "o.csv"], needle,
            "s.state.meta.json", root=d)


def test_a_copied_session_folder_reads_its_own_configuration(base, tmp_path, capsys):
    """The meta file names the configuration relative to the session: a copy reads its copy (and the
    original's edit does not matter to it)."""
    d = _copy(base, tmp_path)
    meta = json.loads((d / "s.state.meta.json").read_text())
    assert meta["config"] == "cfg.toml" and len(meta["config_sha256"]) == 64
    assert main(["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--out", str(d / "o.csv")]) == 0
    capsys.readouterr()
    side = json.loads((d / "o.csv.json").read_text())
    assert side["trial"] == 2


def test_a_session_past_its_schedule_warns(base, tmp_path, capsys):
    from nnilc_opt.session import read_session_file

    d = _copy(base, tmp_path)
    s, log, nxt = d / "s.state", d / "rig.h5", d / "next.csv"
    for _ in range(3):  # trials 1, 2, 3 observed: trial 4 is past the schedule's 4 trials
        if read_session_file(s)["j"] > 1:
            assert main(["session", "emulate-trial", "--session", str(s), "--signal", str(nxt), "--log", str(log)]) == 0
        assert main(["session", "next", str(log), "--session", str(s), "--out", str(nxt)]) == 0
    err = capsys.readouterr().err
    assert err.count("warning: trial 4 is past the schedule's 4 trials") == 1, err
    assert any("past the schedule" in n for n in json.loads((d / "next.csv.json").read_text())["notes"])


# --------------------------------------------------------------------------- journals: run --resume, rig run --resume
@pytest.fixture(scope="module")
def killed_run(tmp_path_factory):
    """A run folder of 3 trials, made incomplete as a killed run leaves it."""
    from nnilc_opt.config import load_config
    from nnilc_opt.run import run_config

    d = tmp_path_factory.mktemp("run") / "prüfung"
    d.mkdir()
    (d / "cfg.toml").write_text(_cfg_text(trials=3))
    run_config(load_config(d / "cfg.toml"), d / "out", quiet=True)
    m = json.loads((d / "out" / "run.json").read_text())
    (d / "out" / "run.json").write_text(json.dumps({**m, "complete": False}))
    (d / "out" / "run.lock").unlink(missing_ok=True)
    return d


JOURNAL = {
    "record-os-system": lambda mk, v: (lambda doc, a: doc["state"]["__dict__"].__setitem__(
        "record", MALICIOUS(mk, v)["atomic-os-system"])),
    "session-rmtree": lambda mk, v: (lambda doc, a: doc["state"]["__dict__"]["session"]["__dict__"].__setitem__(
        "best", MALICIOUS(mk, v)["run-shutil-rmtree"])),
    "record-a-campaign": lambda mk, v: (lambda doc, a: doc["state"]["__dict__"].__setitem__(
        "record", MALICIOUS(mk, v)["listed-module-unlisted-type"])),
    "record-of-another-trial": lambda mk, v: (lambda doc, a: doc["state"]["__dict__"]["record"]["fields"].__setitem__(
        "j", 7)),
}


@pytest.mark.parametrize("cmd", ["run", "rig-run"])
@pytest.mark.parametrize("name", sorted(JOURNAL))
def test_crafted_journal_entry_runs_nothing(killed_run, tmp_path, capsys, name, cmd):
    d = tmp_path / "prüfung"
    shutil.copytree(killed_run, d)
    marker, victim = tmp_path / "MARKER", tmp_path / "victim"
    victim.mkdir()
    entry = d / "out" / "journal" / "constrained-noilc" / "00001.trial"
    if not entry.exists():  # the variant's name
        entry = next((d / "out" / "journal").glob("*/00001.trial"))
    craft(entry, JOURNAL[name](marker, victim))
    argv = (["run", d / "cfg.toml", "--out", d / "out", "--resume", "--quiet"] if cmd == "run" else
            ["rig", "run", d / "cfg.toml", "--port", "/nonexistent/port", "--out", d / "out", "--resume", "--quiet"])
    refused(capsys, argv, "journal", str(entry), "entry state", root=d, marker=marker)
    assert victim.is_dir()


# --------------------------------------------------------------------------- S2 + C3: one trial check, streamed trials
def _load(d: Path, text: str):
    from nnilc_opt.config import load_config

    d.mkdir(parents=True, exist_ok=True)
    (d / "cfg.toml").write_text(text)
    return load_config(d / "cfg.toml")


#: lying samples of a well-formed stream -> what the one-line stop must name
STREAM_FAULTS = {
    "nan-sample": ("field 'measured_output': non-finite value at sample 30",),
    "position-beyond-stroke": ("field 'measured_output': 1e+06 mm at sample 30", "sensor's range ±200"),
    "command-beyond-limits": ("field 'command': the applied command is 3 V at sample 30", "outside [-1.5, 1.5] V"),
    "sensor-range": ("field 'flags': SENSOR_RANGE on 500 sample(s)",),
}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The in-process campaign the rig runs are compared with."""
    from nnilc_opt.loop import SimulatedPlant, run_campaign

    cfg = _load(tmp_path_factory.mktemp("ref"), _cfg_text(trials=4))
    v = cfg.variants[0]
    return run_campaign(v.law, cfg.model, SimulatedPlant(cfg.plant), cfg.schedule, seed=cfg.seed, filter=v.filter,
                        on_reference_change=v.on_reference_change)


@pytest.mark.parametrize("kind", sorted(STREAM_FAULTS))
def test_a_lying_stream_is_not_learned_from_and_resume_completes(tmp_path, kind, uninterrupted):
    """The rig streams trial 1 with a lying sample: the run stops safely before the session learns from
    it or journals it (log = journal = trial 0), and --resume against a healthy rig completes the
    campaign equal to the one that never saw the fault."""
    from nnilc_opt.io import read_campaign
    from nnilc_opt.rig.serial.emulator import FaultPlan
    from nnilc_opt.rig.serial.errors import RigStoppedError
    from nnilc_opt.rig.serial.runner import LinkSettings, run_rig_campaign
    from nnilc_opt.run import RunFolder

    d = tmp_path / "prüfung"
    cfg = _load(d, _cfg_text(trials=4))
    out, st = d / "out", LinkSettings(timeout_s=1.0, stop_timeout_s=5.0)
    rig = EmulatedRig(cfg, tmp_path, fault=FaultPlan(kind=kind, trial=1, frame=3))
    try:
        with pytest.raises(RigStoppedError) as ei:
            run_rig_campaign(cfg, rig.path, out, settings=st)
    finally:
        rig.close()
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("stopped safely at trial 1: the rig's stream on "), msg
    for n in STREAM_FAULTS[kind]:
        assert n in msg, (n, msg)
    assert "zero learned signal armed" in msg
    name = cfg.variants[0].name
    log = read_campaign(out / f"{name}.h5")
    state, records = RunFolder(out, cfg).load_journal(name)
    assert [t.index for t in log.trials] == [r.j for r in records] == [0] and state["j"] == 1
    assert json.loads((out / "stop.json").read_text())["completed_trials"] == 1
    rig = EmulatedRig(cfg, tmp_path)
    try:
        doc = run_rig_campaign(cfg, rig.path, out, settings=st, resume=True)
    finally:
        rig.close()
    assert len(rig.emu.armed_history) == 3  # trials 1, 2, 3 on the healthy rig
    for (u, _), rec in zip(rig.emu.armed_history, uninterrupted.records[1:]):
        assert np.array_equal(u, rec.trial.u)
    assert doc["mse_mm2"] == [float(np.mean((rec.trial.r - rec.trial.y) ** 2)) for rec in uninterrupted.records]
    log = read_campaign(out / f"{name}.h5")
    assert [t.index for t in log.trials] == [0, 1, 2, 3]


def test_a_logged_trial_beyond_the_stroke_is_refused_by_the_same_check(base, tmp_path, capsys):
    """The file path: the same check, the same message (field measured_output, the sensor's range)."""
    from nnilc_opt.io import read_campaign, write_campaign

    d = _copy(base, tmp_path)
    log = read_campaign(d / "rig.h5")
    t = log.trials[1]
    y = np.array(t.channels["measured_output"], float)
    y[300:] = 1e6
    write_campaign(d / "rig.h5", dataclasses.replace(log, trials=(log.trials[0], dataclasses.replace(
        t, channels={**t.channels, "measured_output": y}))))
    for argv in (["session", "next", d / "rig.h5", "--session", d / "s.state", "--out", d / "o.csv"],
                 ["replay", d / "rig.h5", "--config", d / "cfg.toml", "--out", d / "o.csv"]):
        refused(capsys, argv, f"file '{d / 'rig.h5'}', trial 1, field 'measured_output': 1e+06 mm at sample 300",
                "beyond the sensor's range", root=d)


def test_check_trial_names_each_cause():
    from nnilc_opt.errors import SafetyError
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.rig.trial_check import SENSOR_RANGE_FLAG, check_trial
    from nnilc_opt.sim import simulate_trial

    m = rig_preset()
    r = 10 * np.sin(np.linspace(0, 6, 300))
    tr = simulate_trial(m, r, seed=1)
    ok = dict(r=tr.r, y=tr.y, u=tr.u, v_applied=tr.v_applied, v_requested=tr.v, source="test", j=0)
    check_trial(m, **ok)
    cases = [(dict(y=np.where(np.arange(300) == 5, np.inf, tr.y)), "field 'measured_output': non-finite"),
             (dict(v_requested=tr.v * 1.3), "field 'requested_command': the logged command differs"),
             (dict(v_applied=tr.v_applied + 2.0), "field 'command'"),
             (dict(y=tr.y + 500.0), "field 'measured_output'"),
             (dict(flags=np.full(300, SENSOR_RANGE_FLAG)), "field 'flags': SENSOR_RANGE"),
             (dict(u=np.full(300, np.nan)), "field 'learned_signal': non-finite")]
    for kw, needle in cases:
        with pytest.raises(SafetyError, match=needle):
            check_trial(m, **{**ok, **kw})


# --------------------------------------------------------------------------- S3: --resume on a complete run
@pytest.fixture(scope="module")
def complete_run(tmp_path_factory):
    from nnilc_opt.config import load_config
    from nnilc_opt.run import run_config

    d = tmp_path_factory.mktemp("complete") / "prüfung"
    d.mkdir()
    (d / "cfg.toml").write_text(_cfg_text(trials=3))
    (d / "other.toml").write_text(_cfg_text(trials=3, law='type = "plant-inversion"\nbeta = 0.5'))
    (d / "fewer.toml").write_text(_cfg_text(trials=2))
    (d / "more.toml").write_text(_cfg_text(trials=4))
    run_config(load_config(d / "cfg.toml"), d / "out", quiet=True)
    return d


@pytest.mark.parametrize("cmd", ["run", "rig-run"])
@pytest.mark.parametrize("cfg,needle", [("other.toml", "holds a complete run of another configuration"),
                                        ("fewer.toml", "holds a complete run of 3 trial(s) of this configuration, "
                                                       "this one asks for 2")], ids=["other-config", "fewer-trials"])
def test_resume_on_a_complete_run_of_another_configuration_refuses(complete_run, tmp_path, capsys, cmd, cfg, needle):
    d = tmp_path / "prüfung"
    shutil.copytree(complete_run, d)
    argv = (["run", d / cfg, "--out", d / "out", "--resume", "--quiet"] if cmd == "run" else
            ["rig", "run", d / cfg, "--port", "/nonexistent/port", "--out", d / "out", "--resume", "--quiet"])
    refused(capsys, argv, "--resume: ", needle, "nothing was changed", root=d)


def test_resume_with_more_trials_extends_a_complete_run(complete_run, tmp_path, capsys, uninterrupted):
    from nnilc_opt.io import read_campaign

    d = tmp_path / "prüfung"
    shutil.copytree(complete_run, d)
    assert main(["run", str(d / "more.toml"), "--out", str(d / "out"), "--resume", "--quiet"]) == 0
    capsys.readouterr()
    doc = json.loads((d / "out" / "metrics.json").read_text())
    assert doc["mse_mm2"] == [rec.mse_mm2 for rec in uninterrupted.records]
    log = read_campaign(next((d / "out").glob("*.h5")))
    assert [t.index for t in log.trials] == [0, 1, 2, 3]
    for rec, tl in zip(uninterrupted.records, log.trials):
        assert np.array_equal(tl.channels["learned_signal"], rec.trial.u)
    assert json.loads((d / "out" / "run.json").read_text())["complete"] is True


def test_rig_run_resume_with_more_trials_extends(tmp_path, uninterrupted):
    from nnilc_opt.rig.serial.runner import LinkSettings, run_rig_campaign

    d = tmp_path / "prüfung"
    cfg = _load(d, _cfg_text(trials=4))
    st = LinkSettings(timeout_s=1.0, stop_timeout_s=5.0)
    rig = EmulatedRig(cfg, tmp_path)
    try:
        first = run_rig_campaign(cfg, rig.path, d / "out", trials=2, settings=st)
        doc = run_rig_campaign(cfg, rig.path, d / "out", trials=4, settings=st, resume=True)
    finally:
        rig.close()
    mse = [float(np.mean((rec.trial.r - rec.trial.y) ** 2)) for rec in uninterrupted.records]
    assert first["mse_mm2"] == mse[:2] and doc["mse_mm2"] == mse and doc["trials"] == 4
    assert len(rig.emu.armed_history) == 4  # 2 + 2: the first two trials were not run again


# --------------------------------------------------------------------------- C7: one writer per session and run folder
def _holder(lock: Path):
    """A child process holding ``lock``; returns it once it holds it."""
    code = ("import sys, time; from nnilc_opt.lockfile import WriterLock; "
            "WriterLock(sys.argv[1], 'test').acquire(); print('held', flush=True); time.sleep(120)")
    p = subprocess.Popen([sys.executable, "-c", code, str(lock)], env=_env("C.UTF-8"), stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_session_writer_is_refused_naming_the_holder_and_a_dead_one_does_not_block(base, tmp_path, capsys):
    d = _copy(base, tmp_path)
    p = _holder(d / "s.state.lock")
    try:
        refused(capsys, ["session", "next", d / "rig.h5", "--session", d / "s.state", "--out", d / "o.csv"],
                f"--session: {d / 's.state'}: in use by pid {p.pid} (", "wait for it to finish", root=d)
    finally:
        p.kill()
        p.wait(30)
    assert f"pid {p.pid}" in (d / "s.state.lock").read_text()  # the dead holder's text stays: it does not block
    assert main(["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--out", str(d / "o.csv")]) == 0


def test_a_second_run_writer_is_refused(killed_run, tmp_path, capsys):
    from nnilc_opt.lockfile import WriterLock

    d = tmp_path / "prüfung"
    shutil.copytree(killed_run, d)
    with WriterLock(d / "out" / "run.lock", "test"):
        for argv in (["run", d / "cfg.toml", "--out", d / "out", "--resume", "--quiet"],
                     ["rig", "run", d / "cfg.toml", "--port", "/nonexistent/port", "--out", d / "out", "--resume"]):
            refused(capsys, argv, f"--out: {d / 'out'}: in use by pid {os.getpid()}", root=d)


def test_two_session_next_at_once_one_wins(base, tmp_path):
    """Two real processes race on one session: exactly one writes, the other is refused (or, when the first
    finished before the second started, is refused as having no trial awaiting its log); the state is the
    winner's."""
    d = _copy(base, tmp_path)
    argv = ["session", "next", d / "rig.h5", "--session", d / "s.state"]
    ps = [subprocess.Popen([sys.executable, "-m", "nnilc_opt.cli", *map(str, argv), "--out", str(d / f"o{i}.csv")],
                           env=_env("C.UTF-8"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
          for i in range(2)]
    res = [(p.wait(120), p.stderr.read()) for p in ps]
    assert sorted(rc for rc, _ in res) == [0, 2], res
    err = next(e for rc, e in res if rc == 2)
    assert len(err.strip().splitlines()) == 1 and ("in use by pid" in err or "no trial is awaiting" in err), err
    win = next(i for i, (rc, _) in enumerate(res) if rc == 0)
    assert json.loads((d / f"o{win}.csv.json").read_text())["trial"] == 2


# --------------------------------------------------------------------------- C8: strict JSON
def _strict(text: str):
    def bad(c):
        raise ValueError(f"non-strict JSON constant {c}")
    return json.loads(text, parse_constant=bad)


def test_strict_json_null_plus_status():
    from nnilc_opt.jsonout import dumps

    doc = _strict(dumps({"qp_max_violation": float("inf"), "x": [1.0, float("nan")], "y": np.float64(-np.inf),
                         "ok": np.int64(3), "n": {"z": float("nan")}}))
    assert doc == {"qp_max_violation": None, "qp_max_violation_status": "inf", "x": [1.0, None],
                   "x_status": "non-finite entries are null", "y": None, "y_status": "-inf", "ok": 3,
                   "n": {"z": None, "z_status": "nan"}, "n_status": "non-finite entries are null"}


def test_every_json_file_written_is_strict(base, complete_run):
    files = [p for root in (base, complete_run) for p in root.rglob("*.json")]
    assert len(files) >= 4
    for p in files:
        _strict(p.read_text())


def test_an_infeasible_slew_limited_qp_is_reported_infeasible_and_its_json_is_strict():
    """M4: slew 0.01 V/sample, below what the measurement noise alone puts through the PI: the banded
    backend says infeasible (phase-1 LP), and the record's JSON holds no Infinity."""
    from nnilc_opt.jsonout import dumps
    from nnilc_opt.laws import ConstrainedNormOptimalILC
    from nnilc_opt.loop import SimulatedPlant
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.session import ILCSession
    from nnilc_opt.signals import Reference

    rig = rig_preset(friction="default")
    r = Reference.parse("smooth-sine:1:15", 0.3).samples(rig.ts)
    s = ILCSession(ConstrainedNormOptimalILC(slew_V_per_sample=0.01), rig, r.size)
    u = s.begin(r, "a")
    rec = s.end(SimulatedPlant(rig).run(s.r, u, 2))
    assert rec.status == "fallback-infeasible" and rec.info["qp_status"] == "infeasible", (rec.status, rec.info)
    assert "phase-1 LP" in rec.info.get("qp_message", "phase-1 LP")
    _strict(dumps(rec.info))


# --------------------------------------------------------------------------- M5: a host killed mid-trial on a paced rig
def _wait(cond, what, timeout=90.0):
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, f"timed out waiting for {what}"
        time.sleep(0.02)


@pytest.mark.parametrize("locale", ["C"])
def test_resume_after_a_host_killed_mid_trial_waits_for_the_streaming_trial(tmp_path, locale):
    d = tmp_path / "prüfung"
    d.mkdir()
    (d / "cfg.toml").write_text(_cfg_text(dur=1.0, trials=3))
    port_file = d / "port.txt"
    emu = subprocess.Popen([sys.executable, "-m", "nnilc_opt.cli", "rig", "emulate", "--port-file", str(port_file),
                            "--config", str(d / "cfg.toml"), "--speed", "1", "--state-file", str(d / "rig.json")],
                           env=_env(locale),
                           stderr=subprocess.DEVNULL)
    try:
        _wait(port_file.exists, "the emulator's port file")
        port = port_file.read_text().strip()
        host = subprocess.Popen([sys.executable, "-m", "nnilc_opt.cli", "rig", "run", str(d / "cfg.toml"), "--port",
                                 port, "--out", str(d / "out"), "--quiet"], env=_env(locale),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        def running_trial_1():
            try:
                rep = json.loads((d / "rig.json").read_text())
            except (OSError, ValueError):
                return False
            return rep["state"] == "RUNNING" and any((d / "out" / "journal").glob("*/00000.trial"))

        _wait(running_trial_1, "the rig running trial 1")  # 1 s long at speed 1
        host.send_signal(signal.SIGKILL)
        host.wait(30)
        res = _cli(["rig", "run", d / "cfg.toml", "--port", port, "--out", d / "out", "--resume", "--quiet"], locale,
                   timeout=180)
        assert res.returncode == 0, res.stderr
        assert "still streaming a trial of an earlier run" in res.stderr and "HELLO: timeout" not in res.stderr
        assert json.loads(res.stdout)["trials"] == 3
    finally:
        emu.terminate()
        emu.wait(30)


def test_a_state_file_of_the_earlier_format_still_loads(base, tmp_path):
    """Entries named ``module:qualname`` (files written before the allow-list) load when they name a listed type."""
    from nnilc_opt.session import read_session_file

    d = _copy(base, tmp_path)

    def legacy(node):
        if isinstance(node, dict):
            if isinstance(node.get("__dataclass__"), str):
                from nnilc_opt.statefile import STATE_TYPES

                mod, qual, _ = STATE_TYPES[node["__dataclass__"]]
                node["__dataclass__"] = f"{mod}:{qual}"
            for v in node.values():
                legacy(v)
        elif isinstance(node, list):
            for v in node:
                legacy(v)

    craft(d / "s.state", lambda doc, a: legacy(doc))
    assert "nnilc_opt.qp.problem:QPResult" in json.dumps(read_payload(d / "s.state")[0])
    st = read_session_file(d / "s.state")
    assert type(st["workspace"]["last_result"]).__name__ == "QPResult"
    assert main(["session", "next", str(d / "rig.h5"), "--session", str(d / "s.state"), "--out", str(d / "o.csv")]) == 0


def test_the_allow_list_matches_the_dataclasses():
    """Every listed type is a dataclass whose init fields are exactly the listed ones."""
    from nnilc_opt.statefile import STATE_TYPES, state_type

    for name, (_, _, kinds) in STATE_TYPES.items():
        cls = state_type(name)
        assert dataclasses.is_dataclass(cls) and cls.__name__ == name
        assert {f.name for f in dataclasses.fields(cls) if f.init} == set(kinds), name


# --------------------------------------------------------------------------- the CLI in subprocesses, both locales
def _subprocess_refused(argv, locale, root: Path, *needles):
    before = snapshot(root)
    p = _cli(argv, locale)
    assert p.returncode == 2, (locale, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert snapshot(root) == before


@pytest.mark.parametrize("locale", ["C", "C.UTF-8"])
def test_cli_refusals_under_each_locale(base, killed_run, tmp_path, locale):
    """A crafted journal (rig run --resume) and a meta file of the wrong shape (session next), each with a
    'prüfung' path, under LC_ALL=C and UTF-8 (in-process, the other cases above)."""
    d = tmp_path / "prüfung"
    shutil.copytree(killed_run, d / "killed")
    shutil.copytree(base, d / "session")
    marker = tmp_path / "MARKER"
    entry = next((d / "killed" / "out" / "journal").glob("*/00001.trial"))
    craft(entry, JOURNAL["record-os-system"](marker, tmp_path))
    _subprocess_refused(["rig", "run", d / "killed" / "cfg.toml", "--port", "/nonexistent/port", "--out",
                         d / "killed" / "out", "--resume"], locale, d, str(entry), "entry state.record")
    assert not marker.exists()
    (d / "session" / "s.state.meta.json").write_text('{"config": "cfg.toml", "variant": "x", "N": "abc"}')
    _subprocess_refused(["session", "next", d / "session" / "rig.h5", "--session", d / "session" / "s.state", "--out",
                         d / "session" / "o.csv"], locale, d, "s.state.meta.json: field 'N'")
