"""``nnilc-opt check`` as a gate: exit codes, the constrained law's own guarantee, and the shipped examples'
documented verdicts (``examples/README.md``)."""

import json
import re
from pathlib import Path

import pytest

from nnilc_opt.cli import main
from nnilc_opt.cli.check import EXIT_BAD_INPUT, EXIT_GO, EXIT_NO_GO

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples"


def _documented_verdicts() -> dict:
    """``name -> verdict`` from the table of examples/README.md (rows ``| `name.toml` | GO/NO-GO/— | ... |``)."""
    out = {}
    for line in (EX / "README.md").read_text(encoding="utf-8").splitlines():
        m = re.match(r"\|\s*`([\w.-]+\.toml)`\s*\|\s*(GO|NO-GO|not a run configuration)\s*\|", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def test_exit_codes_are_distinct():
    assert len({EXIT_GO, EXIT_BAD_INPUT, EXIT_NO_GO}) == 3 and EXIT_GO == 0


def test_every_shipped_example_has_a_documented_verdict():
    shipped = {p.name for p in EX.glob("*.toml")}
    assert shipped == set(_documented_verdicts()), shipped ^ set(_documented_verdicts())


@pytest.mark.parametrize("name", sorted(_documented_verdicts()))
def test_documented_verdict_is_the_checks_exit_code(name, capsys):
    want = _documented_verdicts()[name]
    rc = main(["check", str(EX / name), "--json"])
    out, err = capsys.readouterr()
    if want == "not a run configuration":
        assert rc == EXIT_BAD_INPUT and "unknown key" in err
        return
    doc = json.loads(out)
    assert doc["go"] == (want == "GO")
    assert rc == (EXIT_GO if want == "GO" else EXIT_NO_GO), doc["go_reasons"]


def test_readme_and_howto_lead_with_go_configurations():
    verdicts = _documented_verdicts()
    used = set()
    for doc in (ROOT / "README.md", ROOT / "docs" / "howto-real-rig.md"):
        for cmd in re.findall(r"nnilc-opt (?:run|session init|rig run|rig emulate[^\n]*--config)\s+(examples/[\w.-]+\.toml)",
                              doc.read_text(encoding="utf-8")):
            used.add(Path(cmd).name)
    assert used, "no run command found"
    assert all(verdicts[n] == "GO" for n in used), {n: verdicts[n] for n in used}


def test_bad_input_exits_2_not_no_go(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[rig]\npreset = "voice-coil"\n[task]\nreference = "smooth-sine:0.5:20"\n[law]\ntype = "plant-inversion"\n'
                   'beta = 7\n')
    assert main(["check", str(bad)]) == EXIT_BAD_INPUT
    assert "law.beta" in capsys.readouterr().err


def test_constrained_law_is_judged_by_its_own_guarantee(tmp_path, capsys):
    """A task on which the unconstrained counterpart's converged command leaves the limits (the 1.5 V of a
    velocity step at t = 0) is GO for the constrained law when the feedback loop alone stays inside its band,
    and NO-GO when the feedback loop alone already leaves it (a band too narrow for the reference)."""
    base = ('[rig]\npreset = "voice-coil"\nfriction = "default"\n[task]\nreference = "sine:0.5:20"\nduration_s = 2.0\n'
            '[law]\ntype = "constrained-noilc"\nwdu = 1e-4\n')
    ok = tmp_path / "ok.toml"
    ok.write_text(base)
    assert main(["check", str(ok), "--json"]) == EXIT_GO
    doc = json.loads(capsys.readouterr().out)
    assert doc["noise"]["verdict"] == "command leaves the limits"  # the unconstrained fixed point needs > 1.5 V
    assert doc["constrained"]["ok"] and doc["constrained"]["binding"]
    narrow = tmp_path / "narrow.toml"
    narrow.write_text(base.replace('wdu = 1e-4\n', 'wdu = 1e-4\nv_min = -0.05\nv_max = 0.05\nmargin_V = 0.01\n'))
    assert main(["check", str(narrow), "--json"]) == EXIT_NO_GO
    doc = json.loads(capsys.readouterr().out)
    assert not doc["constrained"]["ok"]
    assert any(r.startswith("constrained: not guaranteed") for r in doc["go_reasons"])


NMP = '''[rig]
ts = 1e-3
v_min = -5.0
v_max = 5.0
friction = "none"
[rig.controller]
type = "pid"
kp = 0.05
ki = 0.2
kd = 0.002
tf = 0.002
[rig.plant]
type = "tf"
num = [-0.01, 1.0]
den = [0.001, 0.05, 1.0, 0.0]
domain = "s"
[task]
reference = "smooth-sine:1:5"
duration_s = 2.0
[law]
type = "plant-inversion"
beta = 0.5
'''


def test_plant_inversion_of_a_non_minimum_phase_plant_is_no_go_and_says_why(tmp_path, capsys):
    """A tf plant with a right-half-plane zero (s = +100): plant inversion's stable inverse is not monotonic on the
    trial (the check says NO-GO, exit 3) and the hint names the non-minimum-phase zero and the alternatives."""
    cfg = tmp_path / "nmp.toml"
    cfg.write_text(NMP)
    assert main(["check", str(cfg), "--no-robust"]) == EXIT_NO_GO
    out = capsys.readouterr().out
    assert "hint: the loop from u to y has 1 non-minimum-phase zero(s)" in out and 'law.type = "noilc"' in out
    assert "does not settle" in out  # no converged numbers printed for a loop that does not converge
    assert "99.9th percentile |v| — (no converged command)" in out and "e+1" not in out
