"""An emulated rig for the serial-protocol tests: the firmware emulator serving a pseudo-terminal in a thread."""

from __future__ import annotations

import json
import os
import threading


class EmulatedRig:
    """:class:`~nnilc_opt.rig.serial.emulator.RigEmulator` on a pty, in a daemon thread (``path`` is the port).

    ``close()`` stops the thread and waits for it (after which its state file is final) and closes the pty;
    it may be called more than once. ``report()`` reads the emulator's state file.
    """

    def __init__(self, cfg, tmp_path, join_s: float = 10.0, **kw):
        from nnilc_opt.rig.serial.emulator import RigEmulator, open_pty

        self.state = tmp_path / "rig_state.json"
        self.emu = RigEmulator(cfg.plant, seed=cfg.seed, state_file=self.state, keep_tables=True, **kw)
        self.master, self.slave, self.path = open_pty()
        self.stop = threading.Event()
        self.join_s = join_s
        self.th = threading.Thread(target=self.emu.serve, args=(self.master, self.stop), daemon=True)
        self.th.start()

    def close(self):
        self.stop.set()
        self.th.join(self.join_s)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def report(self):
        return json.loads(self.state.read_text())


def campaign_config(name: str, seed: int) -> str:
    """The constrained-NOILC campaign the serial tests run, as TOML with ``{dur}`` and ``{trials}`` left to fill."""
    return f"""name = "{name}"
seed = {seed}

[rig]
preset = "voice-coil"
friction = "default"
architecture = "serial"

[task]
reference = "smooth-sine:0.5:20"
duration_s = {{dur}}
trials = {{trials}}

[law]
type = "constrained-noilc"
we = 1.0
wdu = 1e-4
wu = 0.0
margin_factor = 1.5
"""


def two_trial_session(d, cfg_text: str):
    """In folder ``d``: ``cfg.toml`` from ``cfg_text``, a session (``s.state``) with two emulated trials in
    ``rig.h5`` and the third trial's signal in ``next.csv`` (its lock files removed); returns ``d``."""
    from nnilc_opt.cli import main

    (d / "cfg.toml").write_text(cfg_text)
    s, log, nxt = d / "s.state", d / "rig.h5", d / "next.csv"
    assert main(["session", "init", str(d / "cfg.toml"), "--session", str(s), "--out", str(nxt)]) == 0
    assert main(["session", "emulate-trial", "--session", str(s), "--signal", str(nxt), "--log", str(log)]) == 0
    assert main(["session", "next", str(log), "--session", str(s), "--out", str(nxt)]) == 0
    assert main(["session", "emulate-trial", "--session", str(s), "--signal", str(nxt), "--log", str(log)]) == 0
    for p in d.glob("*.lock"):
        p.unlink()
    return d


def rig_and_inprocess(cfg, tmp_path):
    """``run_rig_campaign`` of ``cfg`` through an :class:`EmulatedRig` and the same campaign in-process:
    ``(the runner's document, the in-process Campaign, the rig)`` (the rig closed; its history kept)."""
    from nnilc_opt.loop import SimulatedPlant, run_campaign
    from nnilc_opt.rig.serial.runner import run_rig_campaign

    rig = EmulatedRig(cfg, tmp_path)
    try:
        doc = run_rig_campaign(cfg, rig.path, tmp_path / "out")
    finally:
        rig.close()
    v = cfg.variants[0]
    camp = run_campaign(v.law, cfg.model, SimulatedPlant(cfg.plant), cfg.schedule, seed=cfg.seed, filter=v.filter,
                        on_reference_change=v.on_reference_change)
    return doc, camp, rig
