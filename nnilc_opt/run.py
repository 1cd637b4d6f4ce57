"""Run a configuration: every variant on the task, transactionally, with resume.

A run folder is a small transaction:

* ``run.json`` is written first with ``"complete": false`` and the configuration's
  SHA-256, and rewritten with ``"complete": true`` (and the list of files) only at the end;
* every trial is journaled durably as it ends (``journal/VARIANT/NNNN.trial``: the trial's
  record and the session state after it, checksummed, written atomically), and the
  campaign log ``VARIANT.h5`` is rewritten atomically after every trial while it is under
  :data:`LOG_REWRITE_BYTES` (then at trial counts that are powers of two), so a killed run
  leaves a valid log of its finished trials and a journal of every one;
* ``--resume`` continues a killed run from its journal (refused when the configuration
  changed); the metrics and logs equal those of an uninterrupted run (wall-clock timings
  aside); on a complete run of the same configuration it does nothing;
* a folder holding an incomplete run is never silently mixed with a new one: without
  ``--resume`` it is refused; a complete previous run is replaced (its files removed
  first, ``run.json`` marking the folder incomplete while the new run is written).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import shutil
import sys
from pathlib import Path

from .jsonout import dumps, finite_json
from .atomic import atomic_write_text, sha256_file
from .config import RunConfig
from .errors import ConfigError
from .loop import SimulatedPlant, run_campaign
from .signals import Campaign

__all__ = ["run_config", "run_variant", "RunFolder"]

RUN_FORMAT = "nnilc-run v1"
#: Size up to which the campaign log is rewritten after every trial (64 MiB).
LOG_REWRITE_BYTES = 64 * 2 ** 20


def run_variant(cfg: RunConfig, variant, seeder=None, progress=None, resume=None, checkpoint=None) -> Campaign:
    """Run one variant of ``cfg`` on the nonlinear simulated plant."""
    return run_campaign(variant.law, cfg.model, SimulatedPlant(cfg.plant), cfg.schedule, seed=cfg.seed,
                        filter=variant.filter, seeder=seeder, on_reference_change=variant.on_reference_change,
                        progress=progress, label=variant.name, resume=resume, checkpoint=checkpoint)


def _changes(cfg: RunConfig) -> list[int]:
    out, k = [], 0
    for _, n in cfg.schedule.segments[:-1]:
        k += n
        out.append(k)
    return out


def config_digest(cfg: RunConfig) -> str:
    """SHA-256 of the configuration's content (its parsed table, keys sorted)."""
    return hashlib.sha256(json.dumps(cfg.raw, sort_keys=True, default=str).encode("utf-8")).hexdigest()


def base_digest(cfg: RunConfig) -> str:
    """SHA-256 of the configuration without its trial count (``[task] trials``, the last schedule
    segment's ``trials``, ``rig run --trials``): two configurations with the same base digest run
    the same trials up to the shorter one's count, so a complete run of one extends to the other."""
    import copy

    raw = copy.deepcopy(dict(cfg.raw))
    raw.pop("rig_run", None)
    task = raw.get("task")
    if isinstance(task, dict):
        task.pop("trials", None)
        sched = task.get("schedule")
        if isinstance(sched, list) and sched and isinstance(sched[-1], dict):
            sched[-1].pop("trials", None)
    return hashlib.sha256(json.dumps(raw, sort_keys=True, default=str).encode("utf-8")).hexdigest()


class RunFolder:
    """The transactional run folder (see the module docstring)."""

    def __init__(self, out: str | Path, cfg: RunConfig):
        self.out = Path(out)
        self.cfg = cfg
        self.digest = config_digest(cfg)
        self.base = base_digest(cfg)
        self._lock = None
        if self.out.exists() and not self.out.is_dir():
            raise ConfigError(f"--out: {self.out} is a file, expected a directory")

    def lock(self) -> None:
        """Take the run folder's writer lock (``OUT/run.lock``) for the life of this process's run;
        a second writer is refused (:class:`~nnilc_opt.lockfile.LockedError` naming the holder)."""
        from .lockfile import WriterLock

        if self._lock is None:
            try:
                self.out.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ConfigError(f"--out: cannot create {self.out} ({exc.strerror or exc})") from None
            self._lock = WriterLock(self.out / "run.lock", f"--out: {self.out}").acquire()

    def unlock(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    @property
    def manifest(self) -> Path:
        return self.out / "run.json"

    def journal_dir(self, variant: str) -> Path:
        return self.out / "journal" / variant

    def previous(self) -> dict | None:
        from .validation import SIDECAR_MAX_BYTES, read_text

        if not self.manifest.exists():
            return None
        try:
            doc = json.loads(read_text(self.manifest, ConfigError, "--out: ", "run manifest (run.json)",
                                       max_bytes=SIDECAR_MAX_BYTES))
            if doc.get("format") != RUN_FORMAT:
                raise ValueError("format")
            return doc
        except (ValueError, OSError):  # ConfigError is a ValueError: a FIFO, a huge or a non-UTF-8 run.json
            return {"complete": False, "corrupt": True}

    def finished(self) -> dict | None:
        """The metrics of a complete run of this very configuration in the folder, if there is one."""
        prev = self.previous()
        if prev is None or not prev.get("complete") or prev.get("config_sha256") != self.digest:
            return None
        from .validation import SIDECAR_MAX_BYTES, read_text

        try:
            doc = json.loads(read_text(self.out / "metrics.json", ConfigError, "--out: ", "metrics file",
                                       max_bytes=16 * SIDECAR_MAX_BYTES))
        except (OSError, ValueError):
            return None
        self.clean()
        return doc

    def planned(self) -> list[str]:
        """The names of the files (and the folder ``journal``) a run of the configuration writes here."""
        names = ["run.json", "metrics.json", "mse.png", "stop.json", "effort_model.nnilc", "journal"]
        for v in self.cfg.variants:
            names += [f"{v.name}.h5", f"{v.name}_last_trial.png"]
        return names

    def check_files(self, prev: dict | None) -> None:
        """The output-path rule (:mod:`nnilc_opt.outputs`) for the run's files: none is an input of the
        configuration (the TOML file, its ``csv:`` references) or a FIFO, device or folder where a file goes;
        and a folder that holds no run (no ``run.json`` of one) holds none of the files the run writes."""
        from .atomic import refuse_special
        from .outputs import config_inputs, same_file

        ins = config_inputs(self.cfg)
        for name in self.planned():
            p = self.out / name
            for k, q in ins.items():
                if same_file(p, q):
                    raise ConfigError(f"--out: {p} is the input {k} ({q}); the run would overwrite it (choose "
                                      "another --out)")
            if name == "journal":
                if p.exists() and (prev is None or not p.is_dir()):
                    raise ConfigError(f"--out: {p} exists and {self.out} holds no run (no run.json); refusing to "
                                      "replace it (remove it or choose another --out)")
                continue
            refuse_special(p, "--out")
            if prev is None and p.exists() and p.stat().st_size > 0:
                raise ConfigError(f"--out: {p} exists and {self.out} holds no run (no run.json lists it); refusing "
                                  "to replace it (remove it or choose another --out)")

    def clean(self) -> None:
        """Remove the temporary files killed writes left in the folder and its journal (:mod:`nnilc_opt.atomic`)."""
        from .atomic import clean_stale_temps

        clean_stale_temps(self.out)
        jd = self.out / "journal"
        if jd.is_dir():
            for d in jd.iterdir():
                if d.is_dir() and not d.is_symlink():
                    clean_stale_temps(d)

    def open(self, resume: bool, *, write: bool = True) -> bool:
        """Prepare the folder; return True when an earlier run is continued. With ``write=False``, make
        every refusal of the folder and change nothing (``rig run`` before the rig has answered HELLO)."""
        prev = self.previous()
        self.check_files(prev)
        if prev is not None and write:
            self.clean()
        if prev is not None and prev.get("corrupt"):
            raise ConfigError(f"--out: {self.manifest} is unreadable; remove the folder or choose another --out")
        if resume and prev is not None:
            same = prev.get("config_sha256") == self.digest
            extends = prev.get("base_sha256") == self.base  # the same configuration up to its trial count
            n_prev, n = prev.get("trials"), self.cfg.schedule.trials
            if prev.get("complete", False):
                if same:  # complete, but its metrics are unreadable: continued from the journal
                    return True
                if extends and isinstance(n_prev, int) and n > n_prev:
                    if write:
                        self._write(False, [])  # extended from the journal: incomplete from here on
                    return True
                if extends:
                    raise ConfigError(f"--resume: {self.out} holds a complete run of {n_prev} trial(s) of this "
                                      f"configuration, this one asks for {n}: nothing to continue; nothing was changed")
                raise ConfigError(f"--resume: {self.out} holds a complete run of another configuration "
                                  f"(config_sha256 {str(prev.get('config_sha256'))[:12]}..., this one "
                                  f"{self.digest[:12]}...); nothing was changed: choose another --out, or run "
                                  "without --resume to replace it")
            if not (same or extends):
                raise ConfigError(f"--resume: {self.out} holds a run of another configuration "
                                  f"(config_sha256 {str(prev.get('config_sha256'))[:12]}..., this one {self.digest[:12]}...)")
            return True
        if prev is not None and not prev.get("complete", False):
            raise ConfigError(f"--out: {self.out} holds an incomplete run (killed?); use --resume to continue it, "
                              "or remove the folder")
        if not write:
            return False
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out: cannot create {self.out} ({exc.strerror or exc})") from None
        self._write(False, [])  # the folder is incomplete from here on
        if prev is not None:  # replace a complete previous run: its files go first
            for name in prev.get("files", []):
                p = self.out / name
                if p.is_file() and p.name != "run.json":
                    p.unlink()
        shutil.rmtree(self.out / "journal", ignore_errors=True)
        return False

    def _write(self, complete: bool, files: list[str], extra: dict | None = None) -> None:
        doc = {"format": RUN_FORMAT, "complete": complete, "config": self.cfg.path, "config_sha256": self.digest,
               "base_sha256": self.base,
               "variants": [v.name for v in self.cfg.variants], "trials": self.cfg.schedule.trials,
               "updated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "files": files}
        doc.update(extra or {})
        atomic_write_text(self.manifest, dumps(doc, indent=2), what="--out")

    def complete(self, files: list[str], extra: dict | None = None) -> None:
        self._write(True, sorted(set(files)), extra)

    # journal ---------------------------------------------------------------
    def journal(self, variant: str, j: int, rec, session) -> None:
        from .session import write_state_file

        d = self.journal_dir(variant)
        d.mkdir(parents=True, exist_ok=True)
        write_state_file(d / f"{j:05d}.trial", {"record": rec, "session": session.state()}, "trial", what="journal")

    def load_journal(self, variant: str) -> tuple[dict, list] | None:
        """The last saved session state and the records of the contiguous finished trials."""
        from .session import check_state, read_state_file
        from .signals import TrialRecord
        from .statefile import SessionFileError, StateContentError

        d = self.journal_dir(variant)
        if not d.is_dir():
            return None
        records, state = [], None
        for j in range(self.cfg.schedule.trials):
            p = d / f"{j:05d}.trial"
            if not p.exists():
                break
            try:
                doc = read_state_file(p, "trial", what="journal")
            except StateContentError:
                raise  # a checksummed entry that is not a journal entry: crafted, never a killed write
            except SessionFileError:
                break  # a damaged last entry: that trial is run again
            where = f"journal: {p}"
            if not isinstance(doc, dict) or set(doc) != {"record", "session"}:
                raise StateContentError(f"{where}: entry state: expected {{record, session}}")
            if not isinstance(doc["record"], TrialRecord) or doc["record"].j != j:
                raise StateContentError(f"{where}: entry state.record: expected the TrialRecord of trial {j}")
            check_state(doc["session"], where)
            records.append(doc["record"])
            state = doc["session"]
        if state is None:
            return None
        return state, records


def set_seeder_identities(seeders: dict, model_file: Path | None) -> None:
    if model_file is None or not model_file.exists():
        return
    ident = sha256_file(model_file)
    for s in seeders.values():
        try:
            s.identity = ident
        except AttributeError:
            pass


def run_config(cfg: RunConfig, out: str | Path, quiet: bool = False, seeders: dict | None = None,
               resume: bool = False) -> dict:
    """Run every variant of ``cfg``; write ``out/metrics.json``, logs and figures; return the metrics.

    Parameters
    ----------
    cfg : RunConfig
    out : path
        The run folder (see the module docstring).
    quiet : bool
        No progress lines on stderr.
    seeders : dict, optional
        Seeder per variant name (default: built from the ``[nn]`` table when a variant seeds).
    resume : bool
        Continue the incomplete run in ``out``.
    """
    if cfg.schedule is None:
        raise ConfigError(f"{cfg.path}: missing [task] table: nothing to run")
    folder = RunFolder(out, cfg)
    if resume:  # read-only, before the lock: a resume of a finished run touches no file
        done = folder.finished()
        if done is not None:  # --resume of a finished run: nothing is left to do
            if not quiet:
                print(f"[run] {folder.out} already holds the complete run of this configuration", file=sys.stderr)
            return done
    folder.lock()  # one writer per run folder
    try:
        return _run_locked(cfg, folder, quiet, seeders, resume)
    finally:
        folder.unlock()


def _run_locked(cfg: RunConfig, folder: RunFolder, quiet: bool, seeders: dict | None, resume: bool) -> dict:
    from .plotting import plot_mse, plot_trial
    from .io import write_campaign
    from .rig.next_trial import campaign_to_log

    resuming = folder.open(resume)
    if not quiet:
        seen = set()
        for ref, _ in cfg.schedule.segments:
            for w in getattr(ref, "warnings", []):
                if w not in seen:
                    seen.add(w)
                    print(f"warning: {w}", file=sys.stderr)
    out = folder.out
    results = {}
    nn_info = None
    files = ["run.json", "metrics.json", "mse.png"]
    model_file = out / "effort_model.nnilc"
    if seeders is None and any(v.seeding for v in cfg.variants):
        from .nn.workflow import build_seeders, obtain_effort_model, parse_nn

        spec = parse_nn(cfg)
        if spec is None:
            raise ConfigError(f"{cfg.path}: a variant has a seeding table but there is no [nn] table")
        if resuming and model_file.exists():
            from . import nn

            effort = nn.TrainedEffortModel.load(model_file)
            nn_info = {"source": str(model_file), "resumed": True}
        else:
            if not quiet:
                print(f"[nn] obtaining the effort network ({'training on ' + str(len(spec.references)) + ' references' if spec.train_law else spec.model})",
                      file=sys.stderr)
            effort, nn_info = obtain_effort_model(cfg, spec, base_dir=Path(cfg.path).parent)
            effort.save(model_file)
        seeders = build_seeders(cfg, effort, announce=not quiet)
        if resuming and any(type(s).__name__ == "OnlineNNSeeder" for s in seeders.values()):
            raise ConfigError("--resume: online fine-tuning changes the network during the run; "
                              "such a run cannot be resumed (run it again without --resume)")
        files.append(model_file.name)
        set_seeder_identities(seeders, model_file)
    for v in cfg.variants:
        def prog(j, rec, name=v.name):
            if not quiet:
                print(f"[{name}] trial {j + 1}/{cfg.schedule.trials}: MSE {rec.mse_mm2:.4g} mm², "
                      f"max|v| {rec.trial.max_abs_command_V:.3f} V, {rec.status}", file=sys.stderr)

        log_path = out / f"{v.name}.h5"

        def checkpoint(j, rec, sess, name=v.name, log_path=log_path):
            folder.journal(name, j, rec, sess)
            # the log is rewritten whole: after every trial while it is small, then at trial counts that
            # are powers of two, so that the rewriting stays O(trials) in all (the journal is per trial)
            size = (j + 1) * rec.trial.N * 6 * 8
            if size <= LOG_REWRITE_BYTES or (j + 1) & j == 0:
                write_campaign(log_path, campaign_to_log(Campaign(law=name, records=tuple(sess.records)), cfg.plant,
                                                         name=name))

        seeder = (seeders or {}).get(v.name)
        previous = folder.load_journal(v.name) if resuming else None
        if previous is not None and len(previous[1]) == cfg.schedule.trials:
            camp = Campaign(law=v.name, records=tuple(previous[1]), meta={"resumed": True})
        else:
            camp = run_variant(cfg, v, seeder=seeder, progress=prog, resume=previous, checkpoint=checkpoint)
        results[v.name] = camp
        write_campaign(log_path, campaign_to_log(camp, cfg.plant, name=v.name))
        plot_trial(camp.records[-1].trial, out / f"{v.name}_last_trial.png", title=f"{v.name}: trial {camp.trials}",
                   ts=cfg.model.ts, limits=(cfg.plant.v_min, cfg.plant.v_max))
        files += [log_path.name, f"{v.name}_last_trial.png"]
    plot_mse({k: c.series("mse_mm2") for k, c in results.items()}, out / "mse.png", changes=_changes(cfg),
             title="MSE per trial")
    metrics = {k: c.metrics() for k, c in results.items()}
    if cfg.single:
        doc = dict(next(iter(metrics.values())))
    else:
        doc = {"variants": metrics, "trials": cfg.schedule.trials}
    doc["config"] = cfg.path
    if nn_info is not None:
        doc["nn"] = nn_info
    if any(getattr(s, "decisions", None) for s in (seeders or {}).values()):  # what each seed was, and why
        doc["seeding"] = {k: list(s.decisions) for k, s in seeders.items() if getattr(s, "decisions", None)}
    doc["reference_changes_after_trial"] = _changes(cfg)
    doc = finite_json(doc)  # what the file holds is what is returned (no Infinity/NaN: null plus a status)
    atomic_write_text(out / "metrics.json", dumps(doc, indent=2), what="--out")
    folder.complete(files)
    return doc
