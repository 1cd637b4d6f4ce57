r"""The real-rig path: logged trials into the persistent session, the next learned signal out.

Between two trials on a rig, this module is what stands between the learning law and the
amplifier. It

1. reads the trial just run from a campaign log (HDF5, or ``.mat``/CSV with a MAP file);
2. **refuses** a log that does not belong to the configuration (sampling time,
   architecture, command limits, controller), a trial whose reference or learned signal is
   not the one the session issued, a trial whose logged requested command is not what the
   configured controller computes from the logged reference, learned signal and measured
   output (``consistency_tol_V``: this catches a corrupted learned-signal channel, a wrong
   unit or a wrong controller independently of the plant and its friction), and a trial
   whose applied command sits at a limit while no requested command was logged (the
   request, hence the next command, would be underestimated);
3. runs the session update (:class:`~nnilc_opt.session.ILCSession`), and
4. **refuses to write** a learned signal that is non-finite (always) or outside its
   physical bound, or whose predicted command
   :math:`\hat v = v_j + T_{vr}\Delta r + T_{vu}\Delta u` leaves the command limits
   (``--allow-violation`` writes it anyway: the amplifier then saturates);
5. writes the next learned signal as CSV plus a JSON sidecar, atomically, each carrying
   the row count and SHA-256 checksums and naming the other, and saves the session state
   (atomic, checksummed). Nothing is written when anything is refused.

Every refusal is a :class:`~nnilc_opt.errors.SafetyError` or
:class:`~nnilc_opt.errors.LogFormatError` naming the file, the trial, the field and the number.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from ..jsonout import dumps
from ..atomic import atomic_write_bytes, atomic_write_text, refuse_same_file, sha256_bytes
from ..errors import ConfigError, LogFormatError, SafetyError
from ..signals import Trial
from .trial_check import LogCheck, check_trial

__all__ = ["LogCheck", "session_lock", "read_meta", "trial_from_log", "check_log_header", "write_next_signal", "read_next_signal",
           "session_init", "session_next", "emulate_trial", "replay_once", "load_any_log"]

SIGNAL_FORMAT = "nnilc_opt next learned signal v2"
#: Most rows of a next-signal CSV (the longest trial of a configuration).
_ROWS_MAX = 2**20
_POS_SCALE = {"mm": 1.0, "m": 1e3, "um": 1e-3}


def load_any_log(path, map_path=None, trials=None, include_partial: bool = False):
    """A campaign log from HDF5, or ``.mat``/CSV with a MAP file (see :mod:`nnilc_opt.io.load`)."""
    from ..io.load import load_log

    return load_log(path, map_path, trials=trials, include_partial=include_partial)


def _fail(file, trial, fld, msg, exc=LogFormatError):
    return exc(f"file {str(file)!r}, trial {trial}, field {fld!r}: {msg}")


def check_log_header(log, model, file) -> None:
    """Refuse a log whose sampling time, architecture, command limits or controller differ from ``model``."""
    if abs(log.ts - model.ts) > 1e-9 * model.ts:
        raise _fail(file, "n/a", "ts", f"the log's sampling time is {log.ts} s, the configuration's {model.ts} s")
    if log.architecture != model.architecture:
        raise _fail(file, "n/a", "architecture", f"the log is {log.architecture!r}, the configuration {model.architecture!r}")
    lo, hi = (float(x) for x in log.command_limits)
    if abs(lo - model.v_min) > 1e-9 or abs(hi - model.v_max) > 1e-9:
        raise _fail(file, "n/a", "command_limits", f"the log's limits are [{lo:g}, {hi:g}] V, the configuration's "
                    f"[{model.v_min:g}, {model.v_max:g}] V")
    # the controller's name is free text in a MAP file; its gains are checked here when the log
    # states them, and its behaviour sample by sample in trial_from_log (command recomputed)
    c = model.controller
    lc = dict(log.controller or {})
    for k in ("Dr", "Dy"):
        if k in lc and lc[k] is not None:
            a, b = float(lc[k]), float(getattr(c, k))
            if abs(a - b) > 1e-9 * max(1.0, abs(b)):
                raise _fail(file, "n/a", f"controller.{k}", f"the log's controller has {k} = {a:g}, the configuration's {b:g}")


def _pos(log, name, x, file, trial):
    unit = log.units.get(name, "mm")
    if unit not in _POS_SCALE:
        raise _fail(file, trial, name, f"unit {unit!r} is not a position unit (mm, m, um)")
    return x * _POS_SCALE[unit]


def trial_from_log(log, index: int | None, model, file, check: LogCheck = LogCheck()) -> tuple[Trial, int, list[str]]:
    """The logged trial ``index`` (default: the last complete one) as a :class:`Trial`, checked.

    Returns ``(trial, index, notes)``.
    """
    check_log_header(log, model, file)
    trials = [t for t in log.trials if t.complete]
    if not trials:
        raise _fail(file, "n/a", "trials", "the log holds no complete trial")
    if index is None:
        tl = trials[-1]
    else:
        tl = next((t for t in log.trials if t.index == index), None)
        if tl is None:
            raise _fail(file, index, "trials", f"no trial with index {index} in the log (it holds "
                        f"{[t.index for t in log.trials]})")
        if not tl.complete:
            raise _fail(file, index, "complete", "the trial is partial; a session step needs a complete trial")
    j = tl.index
    ch = tl.channels
    notes: list[str] = []
    for need in ("reference", "measured_output", "command"):
        if need not in ch:
            raise _fail(file, j, need, "channel missing")
    r = _pos(log, "reference", np.asarray(ch["reference"], float), file, j)
    y = _pos(log, "measured_output", np.asarray(ch["measured_output"], float), file, j)
    v_app = np.asarray(ch["command"], float)
    N = r.size
    if "learned_signal" in ch:
        u = np.asarray(ch["learned_signal"], float)
        if model.architecture == "serial":
            u = _pos(log, "learned_signal", u, file, j)
    else:
        u = np.zeros(N)
        notes.append("the log has no learned_signal channel: taken as zero")
    v_req = np.asarray(ch["requested_command"], float) if "requested_command" in ch else None
    flags = None
    if "flags" in ch:  # the rig protocol's sample flags, logged as an extra channel (docs/log-format.md)
        fl = np.asarray(ch["flags"], float)
        bad = np.flatnonzero(~((fl >= 0) & (fl <= 0xFFFF) & (fl == np.round(fl))))
        if bad.size:
            raise _fail(file, j, "flags", f"{float(fl[bad[0]])!r} at sample {int(bad[0])} (expected the rig protocol's "
                        "16-bit sample flags: integers in [0, 65535])")
        flags = fl.astype(np.int64)
    v, more = check_trial(model, r=r, y=y, u=u, v_applied=v_app, v_requested=v_req, flags=flags,
                          source=f"file {str(file)!r}", j=j, check=check)
    notes += more
    lo, hi = model.v_min, model.v_max
    trial = Trial(r=r, y=y, y_true=y, u=u, v=v, v_applied=v_app, saturated=(v > hi) | (v < lo),
                  meta={"source": log.source, "file": str(file), "index": j})
    return trial, j, notes


# --------------------------------------------------------------------------- next-signal files
def _sidecar(path: Path) -> Path:
    return Path(str(path) + ".json")


def write_next_signal(path, u, v_pred, ts: float, unit: str, meta: dict) -> dict:
    """Write the next learned signal (CSV) and its sidecar (JSON), atomically, cross-checked.

    The CSV header holds the row count and the SHA-256 of the data rows and names the
    sidecar; the sidecar holds the SHA-256 of the whole CSV. A stale sidecar is removed
    before the CSV is replaced, so no pair that reads as valid is ever inconsistent.
    """
    path = Path(path)
    u, v_pred = np.asarray(u, float), np.asarray(v_pred, float)
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v_pred))):
        raise SafetyError(f"{path}: refusing to write non-finite values")
    k = np.arange(u.size)
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([k, k * ts, u, v_pred]), delimiter=",", fmt=["%d", "%.6f", "%.17g", "%.17g"])
    data = buf.getvalue().encode("ascii")
    side = _sidecar(path)
    # the header names the sidecar, whose name may be any Unicode text: UTF-8 (never the locale's encoding)
    header = (f"# {SIGNAL_FORMAT}\n# rows={u.size}; data_sha256={sha256_bytes(data)}; sidecar={side.name}; "
              f"trial={meta.get('trial')}; architecture={meta.get('architecture')}; ts={ts!r}\n"
              f"# k,t_s,learned_signal_{unit},predicted_command_V\n").encode("utf-8")
    blob = header + data
    if side.exists():
        side.unlink()
    atomic_write_bytes(path, blob)
    doc = dict(meta)
    doc.update({"format": SIGNAL_FORMAT, "csv": path.name, "csv_sha256": sha256_bytes(blob), "rows": int(u.size)})
    atomic_write_text(side, dumps(doc, indent=2))
    return doc


def read_next_signal(path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read and verify a file written by :func:`write_next_signal`: ``(u, v_pred, sidecar)``."""
    from ..validation import SIDECAR_MAX_BYTES, read_bytes, read_text

    path = Path(path)
    side = _sidecar(path)
    text = read_text(side, LogFormatError, "", "next-signal sidecar (JSON)", max_bytes=SIDECAR_MAX_BYTES)
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise LogFormatError(f"{side}: unreadable sidecar ({exc})") from None
    rows = doc.get("rows") if isinstance(doc, dict) else None
    if isinstance(rows, bool) or not isinstance(rows, int) or not 0 < rows <= _ROWS_MAX:
        raise LogFormatError(f"{side}: field 'rows' is {rows!r}, expected an integer in [1, {_ROWS_MAX}]")
    # the CSV is bounded by its row count: the header, then at most 4 numbers of %.17g per row
    blob = read_bytes(path, LogFormatError, "", "next-signal CSV", max_bytes=4096 + 2 * len(str(side)) + 96 * rows)
    if doc.get("csv_sha256") != sha256_bytes(blob):
        raise LogFormatError(f"{path}: does not match its sidecar {side.name} (csv_sha256): stale or modified")
    lines = blob.split(b"\n", 3)
    if len(lines) < 4 or lines[0].decode("ascii", "replace") != f"# {SIGNAL_FORMAT}":
        raise LogFormatError(f"{path}: not a {SIGNAL_FORMAT!r} file")
    try:
        fields = dict(p.split("=", 1) for p in lines[1].decode("utf-8").lstrip("# ").split("; ") if "=" in p)
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}: header line 2 is not UTF-8 text") from None
    data = lines[3]
    if fields.get("data_sha256") != sha256_bytes(data):
        raise LogFormatError(f"{path}: data checksum mismatch (data_sha256)")
    arr = np.loadtxt(io.BytesIO(data), delimiter=",", ndmin=2)
    if arr.shape[0] != int(fields.get("rows", -1)) or arr.shape[0] != doc.get("rows"):
        raise LogFormatError(f"{path}: {arr.shape[0]} rows, the header says {fields.get('rows')}")
    return arr[:, 2].copy(), arr[:, 3].copy(), doc


# --------------------------------------------------------------------------- session commands
def _variant(cfg, name):
    v = cfg.variants[0] if name is None else next((x for x in cfg.variants if x.name == name), None)
    if v is None:
        raise ConfigError(f"--variant: {name!r} is not in the configuration ({[x.name for x in cfg.variants]})")
    return v


def _build_session(cfg, variant, N: int, out_dir: Path | None, model_file=None):
    from ..atomic import sha256_file
    from ..session import ILCSession

    seeder = None
    if variant.seeding:
        from .. import nn
        from ..nn.workflow import build_seeders, obtain_effort_model, parse_nn

        spec = parse_nn(cfg)
        if spec is None:
            raise ConfigError(f"{cfg.path}: variant {variant.name!r} seeds but there is no [nn] table")
        if model_file is not None and Path(model_file).exists():
            effort = nn.TrainedEffortModel.load(model_file)
        else:
            effort, _ = obtain_effort_model(cfg, spec, base_dir=Path(cfg.path).parent)
            if model_file is not None:
                effort.save(model_file)
        seeder = build_seeders(cfg, effort).get(variant.name)
        if seeder is not None and model_file is not None:
            seeder.identity = sha256_file(model_file)
    return ILCSession(variant.law, cfg.model, N, filter=variant.filter, seeder=seeder,
                      on_reference_change=variant.on_reference_change)


def _reference(cfg, j: int, fallback=None):
    if cfg.schedule is not None:
        refs = cfg.schedule.expand()
        ref = refs[min(j, len(refs) - 1)]
        return ref.samples(cfg.model.ts), ref.label
    if fallback is None:
        raise ConfigError(f"{cfg.path}: the configuration has no [task] table; the reference comes from the log")
    return fallback


def _meta_path(session_path: Path) -> Path:
    return Path(str(session_path) + ".meta.json")

META_FORMAT = "nnilc-session-meta v2"


def _meta_doc(config_path, session_path: Path, variant: str, N: int) -> dict:
    """The session's meta file: the configuration by a path relative to the session's folder (a copied
    session folder reads its own copy) and by the SHA-256 of its bytes (an edit is noticed)."""
    import os

    from ..atomic import sha256_file

    cp = Path(config_path).resolve()
    try:
        rel = os.path.relpath(cp, session_path.resolve().parent)
    except ValueError:  # another drive (Windows): only the absolute path is known
        rel = str(cp)
    return {"format": META_FORMAT, "config": rel, "config_abs": str(cp), "config_sha256": sha256_file(cp),
            "variant": variant, "N": N}


def read_meta(session_path) -> dict:
    """The session's meta file, checked for shape: one :class:`~nnilc_opt.session.SessionFileError`
    naming the file and the field for anything else."""
    from ..session import SessionFileError

    import stat

    mp = _meta_path(Path(session_path))
    limit = 1 << 20
    try:
        if not stat.S_ISREG(mp.stat().st_mode):
            raise SessionFileError(f"--session: {mp}: not a regular file, expected a session meta file")
        with open(mp, "rb") as f:  # bounded: a meta file is a few hundred bytes
            raw = f.read(limit + 1)
    except OSError as exc:
        raise SessionFileError(f"--session: {session_path}: missing or unreadable {mp.name} "
                               f"({exc.strerror or exc}; run 'nnilc-opt session init')") from None
    if len(raw) > limit:
        raise SessionFileError(f"--session: {mp}: larger than {limit} bytes, not a session meta file")
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise SessionFileError(f"--session: {mp}: not JSON ({' '.join(str(exc).split())[:120]})") from None
    if not isinstance(meta, dict):
        raise SessionFileError(f"--session: {mp}: is a JSON {type(meta).__name__}, expected an object "
                               "{config, variant, N}")
    for k, ok, want in (("config", lambda x: isinstance(x, str) and x != "", "a path"),
                        ("variant", lambda x: isinstance(x, str), "a variant name"),
                        ("N", lambda x: isinstance(x, int) and not isinstance(x, bool) and 0 < x <= 10**8,
                         "an integer trial length > 0"),
                        ("config_sha256", lambda x: x is None or isinstance(x, str) and len(x) == 64,
                         "a SHA-256 (hex)")):
        if k not in meta and k == "config_sha256":
            continue  # a meta file of an earlier version: no digest to compare
        if k not in meta:
            raise SessionFileError(f"--session: {mp}: field {k!r}: missing")
        if not ok(meta[k]):
            raise SessionFileError(f"--session: {mp}: field {k!r}: expected {want}, got {meta[k]!r:.60}")
    return meta


def _session_config(session_path: Path, meta: dict, config_path, notes: list[str]) -> Path:
    """The configuration a session command uses: ``--config``, or the one stored in the meta file
    (relative to the session's folder), refused when it was deleted or edited since ``session init``
    (an explicit ``--config`` of other content is noted in ``notes``)."""
    from ..atomic import sha256_file
    from ..session import SessionFileError

    mp = _meta_path(session_path)
    want = meta.get("config_sha256")
    if config_path is not None:
        p = Path(config_path)
        if want is not None and p.is_file() and sha256_file(p) != want:
            notes.append(f"--config: {p} is not the configuration the session was started with "
                         f"(SHA-256 {sha256_file(p)[:12]}..., {mp.name} says {want[:12]}...)")
        return p
    stored = Path(meta["config"])
    p = stored if stored.is_absolute() else session_path.parent / stored
    if not p.is_file():
        raise SessionFileError(f"--session: {mp}: field 'config': {p} does not exist (deleted or moved since "
                               "'session init'); pass --config")
    if want is not None and sha256_file(p) != want:
        raise SessionFileError(f"--session: {mp}: field 'config_sha256': {p} was edited since 'session init' "
                               f"(SHA-256 {sha256_file(p)[:12]}..., stored {want[:12]}...); restore it, or pass "
                               "--config to use the edited one")
    return p


def _check_issued(sess, trial, file, check: LogCheck):
    """The logged reference and learned signal are the issued tables
    (:func:`~nnilc_opt.rig.trial_check.check_issued`); return the trial to learn from (a decimally rounded
    copy is replaced by the issued values) and the notes."""
    import dataclasses

    from .trial_check import check_issued

    notes, fields = [], {}
    for name, attr, logged, issued, unit in (("reference", "r", trial.r, sess.r, "mm"),
                                            ("learned_signal", "u", trial.u, sess.u, sess.model.u_unit)):
        vals, more = check_issued(name, logged, issued, unit=unit, source=f"file {str(file)!r}", j=sess.j,
                                  check=check)
        notes += more
        if more:
            fields[attr] = vals
    return (dataclasses.replace(trial, **fields) if fields else trial), notes


def _finish(sess, cfg, out, session_path, allow_violation, extra: dict) -> dict:
    """Check the issued signal of the session, write it and save the session."""
    from .trial_check import check_table

    u, v_pred, j = sess.u, sess.v_pred, sess.j
    check_table(cfg.model, sess.r, u, v_pred, allow_violation, j, law=sess.law,
                status=extra.get("status"), action="nothing written")
    lo, hi = cfg.model.v_min, cfg.model.v_max
    viol = float(max(np.max(v_pred - hi), np.max(lo - v_pred), 0.0))
    meta = {"trial": j, "law": sess.law.name if hasattr(sess.law, "name") else type(sess.law).__name__,
            "architecture": cfg.model.architecture, "ts": cfg.model.ts, "limits_V": [lo, hi],
            "max_abs_predicted_command_V": float(np.max(np.abs(v_pred))), "predicted_violation_V": viol,
            "session": str(session_path) if session_path else None}
    meta.update(extra)
    doc = write_next_signal(out, u, v_pred, cfg.model.ts, cfg.model.u_unit, meta)
    if session_path is not None:
        sess.save(session_path)
    return doc


def session_lock(session_path):
    """The writer lock of a session (``SESSION.lock``): one ``session init``/``next`` at a time."""
    from ..lockfile import WriterLock

    return WriterLock(Path(str(session_path) + ".lock"), f"--session: {session_path}")


def _signal_outputs(out: Path) -> list:
    """The next signal and its sidecar, as outputs of the output-path rule (:mod:`nnilc_opt.outputs`)."""
    from ..outputs import Output

    return [Output(out, "next-signal", "--out"), Output(_sidecar(out), "next-signal-sidecar", "--out (sidecar)")]


def _clean(*folders: Path) -> None:
    """Remove the temporary files killed writes left in the folders of a session (:mod:`nnilc_opt.atomic`)."""
    from ..atomic import clean_stale_temps

    for d in {Path(f).parent if not Path(f).is_dir() else Path(f) for f in folders}:
        clean_stale_temps(d)


def session_init(config_path, session_path, out, variant=None, force: bool = False) -> dict:
    """``nnilc-opt session init``: a new session; writes the first trial's learned signal."""
    Path(session_path).parent.mkdir(parents=True, exist_ok=True)  # the lock file lives beside the session
    with session_lock(session_path):
        return _session_init(config_path, session_path, out, variant, force)


def _session_init(config_path, session_path, out, variant=None, force: bool = False) -> dict:
    from ..config import load_config
    from ..outputs import Output, check_outputs, config_inputs

    session_path, out = Path(session_path), Path(out)
    refuse_same_file(out, {"CONFIG": config_path, "--session": session_path})
    refuse_same_file(session_path, {"CONFIG": config_path}, what="--session")
    if session_path.exists() and not force:
        raise ConfigError(f"--session: {session_path} exists; a session is initialised once (use --force to start over)")
    cfg = load_config(config_path)
    v = _variant(cfg, variant)
    state = [Output(session_path, "state", "--session", force_needed=True),
             Output(_meta_path(session_path), "session-meta", "--session (meta file)", force_needed=True)]
    if v.seeding:
        state.append(Output(Path(str(session_path) + ".nnilc"), "nn-model", "--session (model file)",
                            force_needed=True))
    check_outputs(state + _signal_outputs(out), config_inputs(cfg), force=force)
    _clean(session_path, out)
    if cfg.schedule is None:
        raise ConfigError(f"{cfg.path}: missing [task] table (needed to know the reference and the trial length)")
    r, label = _reference(cfg, 0)
    sess = _build_session(cfg, v, r.size, session_path.parent, model_file=Path(str(session_path) + ".nnilc")
                          if v.seeding else None)
    sess.begin(r, label)
    atomic_write_text(_meta_path(session_path), dumps(_meta_doc(config_path, session_path, v.name, int(r.size)),
                                                      indent=2))
    return _finish(sess, cfg, out, session_path, False, {"reference": label, "status": "initial"})


def _session_inputs(session_path: Path, config_path) -> dict:
    """Every file a session command reads: the state, its meta and model files, the configuration (the
    one given, else the one the meta names) and the configuration's references."""
    session_path = Path(session_path)
    ins = {"--session": session_path, "the session's meta file": _meta_path(session_path),
           "the session's model file": Path(str(session_path) + ".nnilc"),
           "the session's lock file": Path(str(session_path) + ".lock")}
    cfg_path = config_path
    if cfg_path is None:
        from ..session import SessionFileError

        try:
            stored = Path(read_meta(session_path)["config"])  # relative to the session's folder (meta v2)
            cfg_path = stored if stored.is_absolute() else session_path.parent / stored
        except SessionFileError:  # a bad meta file is reported by _open_session
            cfg_path = None
    if cfg_path is not None:
        ins["--config" if config_path is not None else "the session's configuration"] = Path(cfg_path)
        from ..outputs import config_file_references

        ins.update({f"the reference CSV of {k}": p for k, p in config_file_references(cfg_path)})
    return ins


def _open_session(session_path, config_path=None, variant=None):
    from ..config import load_config
    from ..session import SessionFileError

    session_path = Path(session_path)
    meta = read_meta(session_path)
    _clean(session_path)
    notes: list[str] = []
    cfg_path = _session_config(session_path, meta, config_path, notes)
    cfg = load_config(cfg_path)
    v = _variant(cfg, variant or meta["variant"])
    sess = _build_session(cfg, v, meta["N"], session_path.parent,
                          model_file=Path(str(session_path) + ".nnilc") if v.seeding else None)
    sess.load(session_path)
    return sess, cfg, notes


def session_next(log_path, session_path, out, *, config_path=None, variant=None, map_path=None,
                 allow_violation: bool = False, check: LogCheck = LogCheck()) -> dict:
    """``nnilc-opt session next``: observe the logged trial the session issued; write the next signal."""
    with session_lock(session_path):
        return _session_next(log_path, session_path, out, config_path=config_path, variant=variant,
                             map_path=map_path, allow_violation=allow_violation, check=check)


def _session_next(log_path, session_path, out, *, config_path=None, variant=None, map_path=None,
                  allow_violation: bool = False, check: LogCheck = LogCheck()) -> dict:
    from ..outputs import check_outputs

    out = Path(out)
    refuse_same_file(out, {"LOG": log_path, "--session": session_path, "--config": config_path, "--map": map_path})
    check_outputs(_signal_outputs(out), {"LOG": log_path, "--map": map_path,
                                         **_session_inputs(Path(session_path), config_path)})
    _clean(out)
    sess, cfg, cfg_notes = _open_session(session_path, config_path, variant)
    if not sess.issued:
        raise ConfigError(f"--session: {session_path}: no trial is awaiting its log")
    log = load_any_log(log_path, map_path, include_partial=True)  # a partial trial j is refused by name below
    trial, j, notes = trial_from_log(log, sess.j, cfg.model, log_path, check)
    notes = cfg_notes + notes
    trial, more = _check_issued(sess, trial, log_path, check)
    notes = notes + more
    rec = sess.end(trial)
    r, label = _reference(cfg, sess.j, fallback=(trial.r, rec.reference_label))
    if cfg.schedule is not None and sess.j >= cfg.schedule.trials:
        import sys

        w = (f"trial {sess.j} is past the schedule's {cfg.schedule.trials} trials ([task] of {cfg.path}): "
             f"the last reference ({label}) is repeated")
        notes = notes + [w]
        print(f"warning: {w}", file=sys.stderr)
    sess.begin(r, label)
    info = {k: v for k, v in rec.info.items() if isinstance(v, (int, float, str, type(None)))}
    return _finish(sess, cfg, out, Path(session_path), allow_violation,
                   {"from_trial": j, "status": rec.status, "reference": label, "notes": notes,
                    "seeded": bool(sess.seeded), "info": info, "log": str(log_path)})


def replay_once(log_path, config_path, out, *, variant=None, map_path=None, allow_violation: bool = False,
                check: LogCheck = LogCheck(), trials=None, include_partial: bool = False) -> dict:
    """``nnilc-opt replay`` without a session: one update from the last logged trial (no history)."""
    from ..config import load_config
    from ..session import ILCSession

    from ..outputs import check_outputs, config_inputs

    out = Path(out)
    refuse_same_file(out, {"LOG": log_path, "--config": config_path, "--map": map_path})
    cfg = load_config(config_path)
    check_outputs(_signal_outputs(out), {"LOG": log_path, "--map": map_path, **config_inputs(cfg, "--config")})
    _clean(out)
    v = _variant(cfg, variant)
    log = load_any_log(log_path, map_path, trials=trials, include_partial=include_partial)
    last = log.trials[-1]
    if not last.complete:
        raise _fail(log_path, last.index, "complete", "the last selected trial is partial; a replay needs a complete trial")
    trial, j, notes = trial_from_log(log, last.index, cfg.model, log_path, check)
    sess = ILCSession(v.law, cfg.model, trial.N, filter=v.filter, u0=trial.u)
    sess.begin(trial.r, "logged")
    rec = sess.end(trial)
    sess.begin(trial.r, "logged")
    notes = notes + ["stateless replay: no prediction-error history; use 'nnilc-opt session' across trials"]
    info = {k: x for k, x in rec.info.items() if isinstance(x, (int, float, str, type(None)))
            and k != "command_prediction_error_V"}  # no earlier prediction exists in a stateless replay
    return _finish(sess, cfg, out, None, allow_violation, {"from_trial": j, "status": rec.status, "notes": notes,
                                                           "info": info, "log": str(log_path)})


def emulate_trial(session_path, signal_path, log_path, *, config_path=None) -> dict:
    """``nnilc-opt session emulate-trial``: run the issued trial on the simulator as if it were the rig,
    and append it to ``log_path`` (for dry runs of the whole real-rig path)."""
    from ..loop import SimulatedPlant
    from ..io import read_campaign, write_campaign
    from .next_trial import campaign_to_log

    from ..outputs import Output, check_outputs

    check_outputs([Output(Path(log_path), "campaign-log", "--log")],
                  {"--signal": signal_path, "--signal (sidecar)": _sidecar(Path(signal_path)),
                   **_session_inputs(Path(session_path), config_path)})
    sess, cfg, _ = _open_session(session_path, config_path)
    u, _, doc = read_next_signal(signal_path)
    if doc.get("trial") != sess.j:
        raise ConfigError(f"{signal_path}: is the table of trial {doc.get('trial')}, the session awaits trial {sess.j}")
    trial = SimulatedPlant(cfg.plant).run(sess.r, u, cfg.seed + sess.j)
    from ..signals import Campaign, TrialRecord

    rec = TrialRecord(j=sess.j, trial=trial, y_filtered=trial.y, u_next=u, reference_label=sess.label,
                      status="emulated", update_time_s=0.0)
    new = campaign_to_log(Campaign(law="rig", records=(rec,)), cfg.plant, name="emulated rig")
    lp = Path(log_path)
    if lp.exists():
        old = read_campaign(lp)
        import dataclasses

        new = dataclasses.replace(old, trials=tuple(old.trials) + tuple(new.trials))
    write_campaign(lp, new)
    return {"trial": sess.j, "mse_mm2": trial.mse_mm2, "log": str(lp)}
