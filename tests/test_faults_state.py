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
import threading
import time
from pathlib import Path

import numpy as np
import pytest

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
    (d / "cfg.toml").write_text(_cfg_text(trials=4))
    s, log, nxt = d / "s.state", d / "rig.h5", d / "next.csv"
    assert main(["session", "init", str(d / "cfg.toml"), "--session", str(s), "--out", str(nxt)]) == 0
    assert main(["session", "emulate-trial", "--session", str(s), "--signal", str(nxt), "--log", str(log)]) == 0
    assert main(["session", "next", str(log), "--session", str(s), "--out", str(nxt)]) == 0
    assert main(["session", "emulate-trial", "--session", str(s), "--signal", str(nxt), "--log", str(log)]) == 0
    for p in d.glob("*.lock"):
        p.unlink()
    return d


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
