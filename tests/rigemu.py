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
