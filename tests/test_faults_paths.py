"""Fault cases of issue 27 (output paths, bounded readers, locale, sanity bounds): every refusal is exit
status 2, one line naming the file or the key, no input byte changed and no FIFO or device replaced.

The CLI cases run in a workspace whose path has a non-ASCII component (``prüf-ß``), once under
``LC_ALL=C`` and once under a UTF-8 locale: one driver process per locale imports the toolkit once and
forks one child per case (its stderr a file, so the locale's encoding of the message is exercised);
around every case the driver records the SHA-256 of every regular file of the workspace and the inode
and type of every FIFO, device link and sparse 10 GB file, and the time the child took. The refusal of a
10 GB file, a device or a FIFO must take well under 1 s; the tests allow 10 s (a loaded machine).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from nnilc_opt import cli
from nnilc_opt.errors import ConfigError, LogFormatError

ROOT = Path(__file__).resolve().parents[1]
CFG = """name = "faults"
seed = 3
[rig]
preset = "voice-coil"
friction = "default"
[task]
reference = "smooth-sine:1:10"
duration_s = 0.3
trials = 4
[law]
type = "noilc"
"""
GIB10 = 10 * 2**30
LAW_C = '[law]\ntype = "constrained-noilc"\n'
TASK = '[task]\nreference = "smooth-sine:1:10"\nduration_s = 0.3\ntrials = 2\n'


# ---------------------------------------------------------------------------------------------- workspace
def _build_workspace(w: Path) -> None:
    """The files every CLI case refers to (built once; the cases must leave them as they are)."""
    w.mkdir(parents=True)
    (w / "cfg.toml").write_text(CFG, encoding="utf-8")
    cwd = os.getcwd()
    os.chdir(w)
    try:
        assert cli.main(["session", "init", "cfg.toml", "--session", "sitz.state", "--out", "nächst.csv"]) == 0
        assert cli.main(["session", "emulate-trial", "--session", "sitz.state", "--signal", "nächst.csv",
                         "--log", "rig.h5"]) == 0
    finally:
        os.chdir(cwd)
    log = (w / "rig.h5").read_bytes()
    (w / "log-unter-anderem-namen.csv").write_bytes(log)  # a log under a CSV name
    (w / "y.csv.json").write_bytes(log)  # a log where a sidecar would go
    for src, dst in (("sitz.state", "x.csv.json"), ("sitz.state.meta.json", "x.csv.json.meta.json"),
                     ("sitz.state", "rohr.state")):
        shutil.copyfile(w / src, w / dst)
    os.mkfifo(w / "rohr.state.meta.json")  # a session whose meta file is a FIFO
    (w / "m.toml").write_text('format = "csv"\n[channels]\nreference = "r"\n', encoding="utf-8")
    (w / "notiz.txt").write_text("notes of the operator\n", encoding="utf-8")
    (w / "ordner").mkdir()
    os.mkfifo(w / "röhre.fifo")
    (w / "gerät").symlink_to("/dev/null")  # a device at an output path (replacing the link is harmless)
    for name in ("groß.toml", "groß.h5", "groß.csv", "groß.state", "groß.map.toml"):
        with open(w / name, "wb") as f:  # sparse: 10 GiB of zeros, no disk space
            f.truncate(GIB10)
    shutil.copyfile(w / "nächst.csv.json", w / "groß.csv.json")
    (w / "fremd.csv").write_text("t,r,y\n0,0,0\n", encoding="utf-8")
    (w / "latin1.toml").write_bytes('name = "Prüfstand"\n'.encode("latin-1") + CFG.split("\n", 1)[1].encode())
    (w / "utf16.toml").write_bytes(CFG.encode("utf-16"))
    (w / "latin1.map.toml").write_bytes('name = "Prüfstand"\nformat = "csv"\n'.encode("latin-1"))
    for name, ref in (("ref-zero.toml", "csv:/dev/zero"), ("ref-urandom.toml", "csv:/dev/urandom"),
                      ("ref-fifo.toml", "csv:röhre.fifo"), ("ref-huge.toml", "csv:groß.csv")):
        (w / name).write_text(CFG.replace('"smooth-sine:1:10"', f'"{ref}"'), encoding="utf-8")
    bounds = {
        "v-huge.toml": "[rig]\nv_min = -1e300\nv_max = 1e300\n" + TASK + LAW_C,
        "v-tiny.toml": "[rig]\nv_min = -1e-9\nv_max = 1e-9\n" + TASK + LAW_C,
        "verify-tol.toml": TASK + LAW_C + "verify_tol_V = 1e9\n",
        "margin.toml": TASK + LAW_C + "margin_V = 10.0\n",
        "law-span.toml": TASK + LAW_C + "v_min = -1e-4\nv_max = 1e-4\n",
        "stroke.toml": TASK.replace("smooth-sine:1:10", "smooth-sine:1:250") + LAW_C,
        "stroke-plant.toml": "[plant]\nsensor = { stroke_mm = 15.0 }\n" + TASK + LAW_C,
        "stroke-schedule.toml": '[task]\nduration_s = 0.3\nschedule = [{reference = "sine:1:10", trials = 1}, '
                                '{reference = "p2p:300:0.1:0.05", trials = 1}]\n' + LAW_C,
        "nn-budget.toml": "[rig]\npreset = \"voice-coil\"\n[task]\nreference = \"sine:0.5:20\"\nduration_s = 6.0\n"
                          "[law]\ntype = \"plant-inversion\"\n[nn]\ntrain_law = { type = \"plant-inversion\" }\n"
                          "train_frequencies_hz = { start = 0.5, stop = 0.9, count = 1000 }\ntrain_trials = 10000\n",
    }
    for name, text in bounds.items():
        (w / name).write_text(text, encoding="utf-8")
    lauf = w / "lauf"  # a folder holding a log but no run
    lauf.mkdir()
    (lauf / "noilc.h5").write_bytes(log)
    inner = w / "innen"  # a folder whose configuration is where the run writes its metrics
    inner.mkdir()
    (inner / "metrics.json").write_text(CFG, encoding="utf-8")
    os.link(w / "cfg.toml", w / "harter-link.csv")  # the configuration under another name (a hard link)
    (w / "weicher-link.csv").symlink_to("rig.h5")  # the log through a symbolic link
    cwd = os.getcwd()
    os.chdir(w)
    try:
        assert cli.main(["run", "cfg.toml", "--out", "fertig", "--quiet"]) == 0  # another run's folder
    finally:
        os.chdir(cwd)
    sim = w / "sim"  # simulate --out: metrics.json there is a session meta file
    sim.mkdir()
    shutil.copyfile(w / "sitz.state.meta.json", sim / "metrics.json")


#: (id, argv, needles in the one line). Relative paths are inside the workspace.
S = ["--session", "sitz.state"]
CASES = [
    # ---- output paths: inputs, workflow files, FIFOs, devices, folders
    ("C5-out-is-meta-config", ["session", "next", "rig.h5", *S, "--out", "cfg.toml"], ["--out", "cfg.toml", "input"]),
    ("S5-sidecar-is-meta", ["session", "next", "rig.h5", *S, "--out", "sitz.state.meta"],
     ["sitz.state.meta.json", "meta"]),
    ("S5-sidecar-is-a-log", ["session", "next", "rig.h5", *S, "--out", "y.csv"], ["y.csv.json", "campaign log"]),
    ("S5-sidecar-is-the-session", ["session", "next", "rig.h5", "--session", "x.csv.json", "--out", "x.csv"],
     ["x.csv.json", "input"]),
    ("out-is-the-log", ["session", "next", "rig.h5", *S, "--out", "rig.h5"], ["rig.h5", "input"]),
    ("S4-out-is-a-log-by-signature", ["session", "next", "rig.h5", *S, "--out", "log-unter-anderem-namen.csv"],
     ["log-unter-anderem-namen.csv", "campaign log"]),
    ("out-is-a-foreign-file", ["session", "next", "rig.h5", *S, "--out", "notiz.txt"], ["notiz.txt", "did not write"]),
    ("out-is-the-config-by-hard-link", ["session", "next", "rig.h5", *S, "--out", "harter-link.csv"],
     ["harter-link.csv", "input"]),
    ("out-is-the-log-by-symlink", ["session", "next", "rig.h5", *S, "--out", "weicher-link.csv"],
     ["weicher-link.csv", "input"]),
    ("out-in-another-runs-folder", ["session", "next", "rig.h5", *S, "--out", "fertig/metrics.json"],
     ["fertig/metrics.json", "run folder"]),
    ("convert-over-another-runs-log", ["log", "convert", "rig.h5", "--out", "fertig/noilc.h5"],
     ["fertig/noilc.h5", "run folder"]),
    ("out-is-the-session", ["session", "next", "rig.h5", *S, "--out", "sitz.state"], ["sitz.state", "input"]),
    ("C9-out-is-a-fifo", ["session", "next", "rig.h5", *S, "--out", "röhre.fifo"], ["röhre.fifo", "FIFO"]),
    ("C9-out-is-a-device", ["session", "next", "rig.h5", *S, "--out", "gerät"], ["gerät", "character device"]),
    ("out-is-a-folder", ["session", "next", "rig.h5", *S, "--out", "ordner"], ["ordner", "directory"]),
    ("S4-init-session-is-a-log-force", ["session", "init", "cfg.toml", "--session", "rig.h5", "--out", "n2.csv",
                                        "--force"], ["--session", "rig.h5", "campaign log"]),
    ("S4-init-out-is-a-log", ["session", "init", "cfg.toml", "--session", "neu.state", "--out", "rig.h5"],
     ["--out", "rig.h5", "campaign log"]),
    ("init-session-is-the-config", ["session", "init", "cfg.toml", "--session", "cfg.toml", "--out", "n3.csv",
                                    "--force"], ["cfg.toml"]),
    ("init-force-foreign-file", ["session", "init", "cfg.toml", "--session", "notiz.txt", "--out", "n4.csv",
                                 "--force"], ["notiz.txt", "did not write"]),
    ("init-out-is-a-fifo", ["session", "init", "cfg.toml", "--session", "neu2.state", "--out", "röhre.fifo"],
     ["röhre.fifo", "FIFO"]),
    ("C6-convert-out-is-its-map", ["log", "convert", "fremd.csv", "--out", "m.toml", "--map", "m.toml"],
     ["m.toml", "input"]),
    ("convert-out-is-the-config", ["log", "convert", "rig.h5", "--out", "cfg.toml"], ["cfg.toml", "TOML configuration"]),
    ("convert-out-is-a-device", ["log", "convert", "rig.h5", "--out", "gerät"], ["gerät", "character device"]),
    ("replay-out-is-the-config", ["replay", "rig.h5", "--config", "cfg.toml", "--out", "cfg.toml"], ["cfg.toml", "input"]),
    ("replay-out-is-a-state", ["replay", "rig.h5", "--config", "cfg.toml", "--out", "rohr.state"],
     ["rohr.state", "state file"]),
    ("emulate-log-is-the-config", ["session", "emulate-trial", *S, "--signal", "nächst.csv", "--log", "cfg.toml"],
     ["--log", "cfg.toml"]),
    ("emulate-log-is-the-signal", ["session", "emulate-trial", *S, "--signal", "nächst.csv", "--log", "nächst.csv"],
     ["nächst.csv", "input"]),
    ("run-folder-holds-a-foreign-log", ["run", "cfg.toml", "--out", "lauf", "--quiet"], ["lauf", "noilc.h5", "no run"]),
    ("run-writes-over-its-config", ["run", "innen/metrics.json", "--out", "innen", "--quiet"],
     ["metrics.json", "input"]),
    ("simulate-over-a-session-meta", ["simulate", "--out", "sim", "--duration", "1.0"], ["metrics.json", "session meta"]),
    ("reproduce-over-a-session-meta", ["reproduce", "--out", "sim", "--only", "no-such-study"],
     ["metrics.json", "session meta"]),
    ("emulate-port-file-is-the-config", ["rig", "emulate", "--port-file", "cfg.toml", "--config", "cfg.toml"],
     ["--port-file", "cfg.toml"]),
    # ---- readers: devices, FIFOs, 10 GiB files, non-UTF-8, huge selections
    ("C1-config-dev-zero", ["check", "/dev/zero"], ["/dev/zero", "character device"]),
    ("C1-config-dev-urandom", ["check", "/dev/urandom"], ["/dev/urandom", "character device"]),
    ("C1-config-fifo", ["check", "röhre.fifo"], ["röhre.fifo", "FIFO"]),
    ("C1-config-10GiB", ["check", "groß.toml"], ["groß.toml", "larger than"]),
    ("C1-reference-dev-zero", ["check", "ref-zero.toml"], ["task.reference", "/dev/zero", "character device"]),
    ("C1-reference-dev-urandom", ["check", "ref-urandom.toml"], ["task.reference", "/dev/urandom"]),
    ("C1-reference-fifo", ["check", "ref-fifo.toml"], ["task.reference", "röhre.fifo", "FIFO"]),
    ("C1-reference-10GiB", ["check", "ref-huge.toml"], ["task.reference", "groß.csv", "larger than"]),
    ("log-dev-zero", ["log", "validate", "/dev/zero"], ["/dev/zero", "character device"]),
    ("log-fifo", ["log", "validate", "röhre.fifo"], ["röhre.fifo", "FIFO"]),
    ("log-10GiB", ["log", "validate", "groß.h5"], ["groß.h5", "larger than"]),
    ("next-log-dev-urandom", ["session", "next", "/dev/urandom", *S, "--out", "n5.csv"], ["/dev/urandom"]),
    ("map-fifo", ["log", "validate", "fremd.csv", "--map", "röhre.fifo"], ["röhre.fifo", "FIFO"]),
    ("map-10GiB", ["log", "validate", "fremd.csv", "--map", "groß.map.toml"], ["groß.map.toml", "larger than"]),
    ("M1-map-not-utf8", ["log", "validate", "fremd.csv", "--map", "latin1.map.toml"],
     ["latin1.map.toml", "not a UTF-8 text file", "offset"]),
    ("M1-config-not-utf8", ["check", "latin1.toml"], ["latin1.toml", "not a UTF-8 text file"]),
    ("config-utf16", ["check", "utf16.toml"], ["utf16.toml", "UTF-16"]),
    ("session-state-10GiB", ["session", "show", "--session", "groß.state"], ["groß.state", "larger than"]),
    ("session-state-fifo", ["session", "show", "--session", "röhre.fifo"], ["röhre.fifo", "FIFO"]),
    ("session-meta-fifo", ["session", "next", "rig.h5", "--session", "rohr.state", "--out", "n6.csv"],
     ["rohr.state.meta.json", "FIFO"]),
    ("signal-10GiB", ["session", "emulate-trial", *S, "--signal", "groß.csv", "--log", "neu.h5"],
     ["groß.csv", "larger than"]),
    ("replay-log-10GiB", ["replay", "groß.h5", "--config", "cfg.toml", "--out", "n11.csv"], ["groß.h5", "larger than"]),
    ("emulate-signal-fifo", ["session", "emulate-trial", *S, "--signal", "röhre.fifo", "--log", "neu.h5"],
     ["röhre.fifo", "FIFO"]),
    ("run-config-fifo", ["run", "röhre.fifo", "--out", "neu-lauf", "--quiet"], ["röhre.fifo", "FIFO"]),
    ("rig-run-config-dev-zero", ["rig", "run", "/dev/zero", "--port", "/dev/null", "--out", "neu-lauf2"],
     ["/dev/zero", "character device"]),
    ("sweep-config-10GiB", ["sweep", "groß.toml", "--out", "neu-sweep"], ["groß.toml", "larger than"]),
    ("identify-validate-fifo", ["identify", "rig.h5", "--validate", "röhre.fifo"], ["röhre.fifo", "FIFO"]),
    ("C2-replay-trials-billion", ["replay", "rig.h5", "--config", "cfg.toml", "--out", "n7.csv", "--trials",
                                  "0-999999999"], ["trials", "no such trial"]),
    ("C2-convert-trials-huge", ["log", "convert", "rig.h5", "--out", "n8.h5", "--trials",
                                "0-99999999999999999999999"], ["trials", "no such trial"]),
    ("trials-too-many-items", ["replay", "rig.h5", "--config", "cfg.toml", "--out", "n10.csv", "--trials",
                               ",".join(["0"] * 10_001)], ["trials", "more than 10000 items"]),
    # ---- sanity bounds (C4 and the physical bounds of docs/config.md)
    ("bound-v-limits-1e300", ["check", "v-huge.toml"], ["rig.v_min", "[-100, 0]"]),
    ("bound-v-limits-1e-9", ["check", "v-tiny.toml"], ["rig.v_max", "0.01 V"]),
    ("bound-verify-tol-1e9", ["check", "verify-tol.toml"], ["law.verify_tol_V", "[0, 0.001]"]),
    ("bound-margin-10V", ["check", "margin.toml"], ["law.margin_V", "[0, 1.5)"]),
    ("bound-law-span", ["check", "law-span.toml"], ["law.v_max", "0.01 V"]),
    ("C4-reference-beyond-stroke", ["check", "stroke.toml"], ["task.reference", "stroke", "±200 mm"]),
    ("C4-reference-beyond-plant-stroke", ["check", "stroke-plant.toml"], ["task.reference", "plant.sensor.stroke_mm"]),
    ("C4-schedule-beyond-stroke", ["check", "stroke-schedule.toml"], ["task.schedule[1].reference", "±200 mm"]),
    ("bound-nn-training-time", ["check", "nn-budget.toml"], ["nn:", "training time", "1000 references", "budget"]),
    ("bound-consistency-tol", ["session", "next", "rig.h5", *S, "--out", "n9.csv", "--consistency-tol", "1e9"],
     ["--consistency-tol", "5 %"]),
]
#: Cases where a 10 GiB file, a device or a FIFO is an input: refused within 1 s (asserted: 10 s).
FAST = {c[0] for c in CASES if any(k in c[0] for k in ("dev-", "fifo", "10GiB", "urandom"))}

DRIVER = textwrap.dedent(r'''
    import hashlib, json, os, signal, stat, sys, time
    import numpy, h5py, scipy.io  # noqa: F401 - loaded before the forks
    import nnilc_opt.cli as cli, nnilc_opt.config, nnilc_opt.rig.session_io, nnilc_opt.io.load  # noqa: F401
    import nnilc_opt.outputs, nnilc_opt.session, nnilc_opt.run, nnilc_opt.plotting, nnilc_opt.io.hdf5  # noqa: F401
    import matplotlib.figure  # noqa: F401
    cli.build_parser()  # every command module imported once, before the forks
    work, cases = sys.argv[1], json.loads(sys.argv[2])
    os.chdir(work)

    def snapshot():
        out = {}
        for dp, dns, fns in os.walk(work):
            for n in dns + fns:
                if n.endswith(".lock"):
                    continue  # a session's or run folder's writer lock (nnilc_opt.lockfile): owned, its holder line changes
                p = os.path.join(dp, n)
                st = os.lstat(p)
                if stat.S_ISREG(st.st_mode) and st.st_size < 2**30:
                    with open(p, "rb") as f:
                        out[p] = hashlib.sha256(f.read()).hexdigest()
                else:
                    out[p] = [stat.S_IFMT(st.st_mode), st.st_ino, st.st_size, os.readlink(p) if stat.S_ISLNK(st.st_mode) else ""]
        return out

    results = []
    for cid, argv in cases:
        before = snapshot()
        err = os.path.join(work, "..", f"err-{os.getpid()}.txt")
        sys.stdout.flush(); sys.stderr.flush()
        t0 = time.perf_counter()
        pid = os.fork()
        if pid == 0:
            fd = os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(fd, 2)
            nul = os.open(os.devnull, os.O_WRONLY)
            os.dup2(nul, 1)
            signal.alarm(120)
            try:
                rc = cli.main(argv)
            except BaseException:
                import traceback
                traceback.print_exc()
                rc = 99
            sys.stderr.flush(); sys.stdout.flush()
            os._exit(int(rc))
        _, status = os.waitpid(pid, 0)
        dt = time.perf_counter() - t0
        rc = os.waitstatus_to_exitcode(status)
        with open(err, "rb") as f:
            text = f.read().decode("utf-8", "replace")
        os.unlink(err)
        after = snapshot()
        changed = sorted(p for p in set(before) | set(after) if before.get(p) != after.get(p)
                         and p in before)
        results.append({"id": cid, "rc": rc, "err": text, "seconds": dt, "changed": changed,
                        "encoding": sys.stderr.encoding})
    print(json.dumps(results))
''')

LOCALES = {"C": "C", "utf8": "C.UTF-8"}


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    w = tmp_path_factory.mktemp("faults") / "prüf-ß"
    _build_workspace(w)
    return w


@pytest.fixture(scope="module")
def driven(workspace):
    """The results of every CLI case, per locale (one driver process each)."""
    procs = {}
    for name, loc in LOCALES.items():  # the two locales at once, each in a workspace of its own, built alike
        # (a session command takes the session's writer lock: two drivers on one session would refuse each other)
        ws = workspace.parent / f"{workspace.name}-{name}"
        if not ws.exists():
            _build_workspace(ws)
        env = {k: v for k, v in os.environ.items() if not k.startswith("LC_") and k not in ("LANG", "PYTHONUTF8")}
        env.update(LC_ALL=loc, LANG=loc, PYTHONIOENCODING="")
        procs[name] = subprocess.Popen([sys.executable, "-c", DRIVER, str(ws),
                                        json.dumps([[c[0], c[1]] for c in CASES])],
                                       env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out = {}
    for name, p in procs.items():
        stdout, stderr = p.communicate(timeout=600)
        assert p.returncode == 0, stderr.decode("utf-8", "replace")
        out[name] = {r["id"]: r for r in json.loads(stdout)}
    return out


@pytest.mark.parametrize("locale", sorted(LOCALES))
@pytest.mark.parametrize("cid,argv,needles", CASES, ids=[c[0] for c in CASES])
def test_cli_fault_is_refused_in_one_line_and_changes_no_file(driven, locale, cid, argv, needles):
    r = driven[locale][cid]
    err = r["err"]
    assert r["rc"] == 2, err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"nnilc-opt {argv[0]}: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert r["changed"] == [], r["changed"]  # no input's bytes, no FIFO, device link or sparse file
    if cid in FAST:
        assert r["seconds"] < 10.0, r["seconds"]


def test_the_fast_refusals_are_measured(driven):
    """A 10 GiB file, a device or a FIFO as an input: the refusal time of the child (imports done)."""
    times = {cid: max(driven[loc][cid]["seconds"] for loc in LOCALES) for cid in FAST}
    assert len(times) >= 15
    print("\nrefusal times (s): " + json.dumps({k: round(v, 3) for k, v in sorted(times.items())}))
    assert max(times.values()) < 10.0


# ---------------------------------------------------------------------------------------------- M1 locale
def test_a_session_with_non_ascii_names_runs_under_both_locales(tmp_path):
    """``session init``/``emulate-trial``/``next`` with ``--out nächst.csv`` in a non-ASCII folder, as a
    subprocess under ``LC_ALL=C`` and under ``C.UTF-8`` (at once, each in its own folder)."""
    script = textwrap.dedent("""
        import sys
        from nnilc_opt.cli import main
        for argv in (["session", "init", "kfg.toml", "--session", "sitz-ä.state", "--out", "nächst.csv"],
                     ["session", "emulate-trial", "--session", "sitz-ä.state", "--signal", "nächst.csv", "--log", "prüf.h5"],
                     ["session", "next", "prüf.h5", "--session", "sitz-ä.state", "--out", "nächst.csv"]):
            rc = main(argv)
            if rc:
                sys.exit(rc)
    """)
    procs = {}
    for loc in sorted(LOCALES.values()):
        w = tmp_path / f"sitzungsordner-ü-{loc}"
        w.mkdir()
        (w / "kfg.toml").write_text(CFG, encoding="utf-8")
        env = {k: v for k, v in os.environ.items() if not k.startswith("LC_") and k not in ("LANG", "PYTHONUTF8")}
        env.update(LC_ALL=loc, LANG=loc)
        procs[w] = subprocess.Popen([sys.executable, "-c", script], cwd=w, env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE)
    from nnilc_opt.rig.session_io import read_next_signal

    for w, p in procs.items():
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode("utf-8", "replace")
        u, v, doc = read_next_signal(w / "nächst.csv")
        assert doc["trial"] == 1 and doc["csv"] == "nächst.csv" and u.size == 300
        assert "sidecar=nächst.csv.json" in (w / "nächst.csv").read_bytes().decode("utf-8")


# ---------------------------------------------------------------------------------------------- readers
def test_a_utf8_bom_is_accepted_in_config_map_and_csv_reference(tmp_path):
    from nnilc_opt.config import load_config
    from nnilc_opt.io.mapfile import load_map

    t = np.arange(300) * 1e-3
    (tmp_path / "r.csv").write_bytes(b"\xef\xbb\xbft[s],r[mm]\n" + "".join(
        f"{a:.3f},{5 * np.sin(2 * np.pi * a):.6f}\n" for a in t).encode())
    text = CFG.replace('"smooth-sine:1:10"', '"csv:r.csv:r[mm]"')
    (tmp_path / "c.toml").write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    cfg = load_config(tmp_path / "c.toml")
    ref = cfg.schedule.segments[0][0]
    assert ref.source == str(tmp_path / "r.csv") and ref.values.size == 300
    (tmp_path / "m.toml").write_bytes(b"\xef\xbb\xbf" + (ROOT / "examples" / "emps_map.toml").read_bytes())
    assert load_map(tmp_path / "m.toml").fmt == load_map(ROOT / "examples" / "emps_map.toml").fmt


@pytest.mark.parametrize("spec,first_missing", [("0-999999999", 1), ("0,5-99999999999999", 5),
                                                (list(range(3)), 1), (7, 7)])
def test_trial_selections_are_ranges_never_expanded(spec, first_missing):
    from nnilc_opt.io.load import parse_trial_spec, trial_ranges

    with pytest.raises(LogFormatError, match=rf"trial {first_missing}, field 'trials': no such trial"):
        parse_trial_spec(spec, [0])
    assert trial_ranges("0-999999999") == ((0, 999999999),)
    assert parse_trial_spec("1-2,0", range(4)) == (0, 1, 2)
    with pytest.raises(LogFormatError, match="more than 10000 items"):
        parse_trial_spec(",".join(["1"] * 10_001), [1])


def test_bounded_reader_refuses_a_growing_file_and_reads_a_regular_one(tmp_path):
    from nnilc_opt.validation import read_bytes, read_text

    p = tmp_path / "a.txt"
    p.write_bytes(b"\xef\xbb\xbfok\n")
    assert read_text(p, ConfigError, "", "text file", max_bytes=16) == "ok\n"
    with pytest.raises(ConfigError, match=r"a\.txt: .*larger than a text file can be"):
        read_bytes(p, ConfigError, "", "text file", max_bytes=4)


# ---------------------------------------------------------------------------------------------- atomic writer
def test_the_atomic_writer_never_replaces_a_fifo_or_a_folder(tmp_path):
    from nnilc_opt.atomic import atomic_write_bytes

    f = tmp_path / "f.fifo"
    os.mkfifo(f)
    ino = f.stat().st_ino
    with pytest.raises(ConfigError, match="FIFO"):
        atomic_write_bytes(f, b"x")
    assert stat.S_ISFIFO(f.lstat().st_mode) and f.stat().st_ino == ino
    with pytest.raises(ConfigError, match="directory"):
        atomic_write_bytes(tmp_path, b"x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.fifo"]


@pytest.mark.skipif(os.geteuid() != 0, reason="mknod needs root")
def test_the_atomic_writer_never_replaces_a_device_node(tmp_path):
    from nnilc_opt.atomic import atomic_write_bytes

    dev = tmp_path / "full"
    os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 7))  # a /dev/full of our own
    with pytest.raises(ConfigError, match="character device"):
        atomic_write_bytes(dev, b"x")
    assert stat.S_ISCHR(dev.lstat().st_mode)


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temporary_files_of_dead_writers_are_cleaned_and_live_ones_kept(tmp_path):
    from nnilc_opt.atomic import _host_tag, clean_stale_temps

    host = _host_tag()
    dead = tmp_path / f".metrics.json.{host}-{_dead_pid()}.abcd1234.tmp"
    live = tmp_path / f".metrics.json.{host}-{os.getpid()}.abcd1234.tmp"
    other = tmp_path / ".x.y.tmp"
    for p in (dead, live, other):
        p.write_bytes(b"partial")
    assert clean_stale_temps(tmp_path) == [dead]
    assert not dead.exists() and live.exists() and other.exists()


def test_a_write_killed_by_sigkill_leaves_a_temporary_file_the_next_open_removes(tmp_path):
    """A real SIGKILL in the middle of an atomic write: the target keeps its old bytes, the temporary file
    stays until the folder is opened again (a session command, a run folder's open)."""
    import signal

    target = tmp_path / "metrics.json"
    target.write_text("{}\n")
    script = ("import sys\nfrom nnilc_opt.atomic import atomic_path\n"
              f"with atomic_path({str(target)!r}) as tmp:\n"
              "    tmp.write_bytes(b'half of a file')\n    print(tmp, flush=True)\n    sys.stdin.read()\n")
    p = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    tmp = Path(p.stdout.readline().strip())
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    p.stdin.close()
    p.stdout.close()
    assert tmp.exists() and tmp.parent == tmp_path and target.read_text() == "{}\n"
    from nnilc_opt.rig.session_io import _clean

    _clean(tmp_path / "s.state")  # what every session command does first with the folders it writes in
    assert not tmp.exists() and target.read_text() == "{}\n"


def test_a_run_folder_is_cleaned_of_killed_writes_when_it_is_opened_again(tmp_path):
    from nnilc_opt.atomic import _host_tag
    from nnilc_opt.config import parse_config
    from nnilc_opt.run import run_config
    import tomllib

    cfg = parse_config(tomllib.loads(CFG.replace("trials = 4", "trials = 2")),
                       str(tmp_path / "c.toml"))
    out = tmp_path / "lauf"
    run_config(cfg, out, quiet=True)
    stale = [out / f".noilc.h5.{_host_tag()}-{_dead_pid()}.zzzz9999.tmp",
             out / "journal" / "noilc" / f".00001.trial.{_host_tag()}-{_dead_pid()}.yyyy8888.tmp"]
    for p in stale:
        p.write_bytes(b"killed mid-write")
    run_config(cfg, out, quiet=True, resume=True)  # complete: nothing to run; the folder is opened
    assert not any(p.exists() for p in stale)


def test_a_figure_killed_while_plotting_leaves_the_previous_one(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from nnilc_opt.plotting import plot_mse

    p = tmp_path / "mse.png"
    plot_mse({"a": [3.0, 2.0, 1.0]}, p)
    before = p.read_bytes()
    real = Figure.savefig

    def dying(self, fname, **kw):
        with open(fname, "wb") as f:
            f.write(b"\x89PNG half")
        raise KeyboardInterrupt

    monkeypatch.setattr(Figure, "savefig", dying)
    with pytest.raises(KeyboardInterrupt):
        plot_mse({"a": [1.0, 0.5]}, p)
    monkeypatch.setattr(Figure, "savefig", real)
    assert p.read_bytes() == before and sorted(x.name for x in tmp_path.iterdir()) == ["mse.png"]


# ---------------------------------------------------------------------------------------------- the rule
def test_classify_reads_the_kind_from_the_content_not_the_name(workspace):
    from nnilc_opt.outputs import classify

    w = workspace
    assert classify(w / "log-unter-anderem-namen.csv") == "campaign-log"
    assert classify(w / "y.csv.json") == "campaign-log"
    assert classify(w / "x.csv.json") == "state"
    assert classify(w / "sitz.state.meta.json") == "session-meta"
    assert classify(w / "nächst.csv") == "next-signal"
    assert classify(w / "nächst.csv.json") == "next-signal-sidecar"
    assert classify(w / "cfg.toml") == "config"
    assert classify(w / "m.toml") == "map"
    assert classify(w / "notiz.txt") == "other"


def test_a_next_signal_replaces_the_previous_one_and_init_force_replaces_only_a_session(tmp_path):
    """The positive side of the rule: the workflow's own rewrites still work."""
    (tmp_path / "cfg.toml").write_text(CFG, encoding="utf-8")
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert cli.main(["session", "init", "cfg.toml", "--session", "s.state", "--out", "n.csv"]) == 0
        assert cli.main(["session", "init", "cfg.toml", "--session", "s.state", "--out", "n.csv"]) == 2
        assert cli.main(["session", "init", "cfg.toml", "--session", "s.state", "--out", "n.csv", "--force"]) == 0
        assert cli.main(["session", "emulate-trial", "--session", "s.state", "--signal", "n.csv", "--log", "r.h5"]) == 0
        assert cli.main(["session", "next", "r.h5", "--session", "s.state", "--out", "n.csv"]) == 0
        h = hashlib.sha256((tmp_path / "r.h5").read_bytes()).hexdigest()
        assert cli.main(["log", "convert", "r.h5", "--out", "copy.h5"]) == 0
        assert cli.main(["log", "convert", "r.h5", "--out", "copy.h5"]) == 0  # a log over a log: its kind
        assert hashlib.sha256((tmp_path / "r.h5").read_bytes()).hexdigest() == h
    finally:
        os.chdir(cwd)


def test_the_inputs_of_a_configuration_include_its_references_and_network(tmp_path):
    from nnilc_opt.config import load_config
    from nnilc_opt.outputs import config_file_references, config_inputs

    np.savetxt(tmp_path / "r.csv", 5 * np.sin(np.arange(300) * 2e-3 * np.pi))
    text = CFG.replace('"smooth-sine:1:10"', '"csv:r.csv"').replace('type = "noilc"', 'type = "plant-inversion"')
    (tmp_path / "c.toml").write_text(text + '[seeding]\nmode = "nn"\n[nn]\nmodel = "netz.nnilc"\n', encoding="utf-8")
    ins = config_inputs(load_config(tmp_path / "c.toml"))
    assert ins["CONFIG"] == str(tmp_path / "c.toml") and ins["nn.model"] == str(tmp_path / "netz.nnilc")
    assert str(tmp_path / "r.csv") in ins.values()
    assert config_file_references(tmp_path / "c.toml") == [("task.reference", tmp_path / "r.csv")]
