"""Reference forms in TOML: multisine, point-to-point with dwell, smoothed triangle, phase and offset, CSV."""

import numpy as np
import pytest

from nnilc_opt.config import parse_config
from nnilc_opt.errors import NnilcError, SignalError
from nnilc_opt.signals import REFERENCE_FORMS, Reference, SampledReference, parse_reference

TS = 1e-3


def test_p2p_is_a_minimum_jerk_move_with_dwells():
    r = Reference.parse("p2p:30:0.5:0.25", 3.0).samples(TS)
    v = np.diff(r) / TS
    a = np.diff(v) / TS
    assert r.min() == 0.0 and r.max() == pytest.approx(30.0)
    assert np.allclose(r[500:750], 30.0, atol=1e-12)   # dwell at the stroke after the first move
    assert np.allclose(r[1250:1500], 0.0, atol=1e-12)  # and at 0 after the return
    assert abs(v[0]) < 1e-2 and abs(a[0]) < 0.03 * np.max(np.abs(a))  # starts at rest (quintic: zero velocity, acceleration)
    assert np.max(np.abs(v)) == pytest.approx(1.875 * 30 / 0.5, rel=1e-3)  # peak velocity of the quintic


def test_multisine_sums_its_components_and_starts_at_rest():
    ref = Reference.parse("multisine:0.5:10,1.2:5", 6.0)
    r = ref.samples(TS)
    t = np.arange(r.size) * TS
    want = 10 * np.sin(2 * np.pi * 0.5 * t) + 5 * np.sin(2 * np.pi * 1.2 * t)
    assert np.allclose(r[300:], want[300:], atol=1e-12)
    assert r[0] == 0.0 and abs(r[1] - r[0]) / TS < 1e-2  # mm/s: at rest
    assert ref.frequency_hz == 1.2 and ref.label == "multisine:0.5:10,1.2:5"


def test_triangle_phase_offset_and_warnings():
    tri = Reference.parse("triangle:0.5:20", 4.0)
    r = tri.samples(TS)
    assert r.max() == pytest.approx(20.0, rel=1e-6) and r.min() == pytest.approx(-20.0, rel=1e-6)
    v = np.diff(r) / TS
    # nearly constant speed between the rounded corners (the rounding raises it ~10 % above 4 f A)
    assert np.percentile(np.abs(v), 80) / np.percentile(np.abs(v), 20) < 1.2
    s = Reference.parse("sine:0.5:20:90:5", 4.0).samples(TS)
    assert s[0] == pytest.approx(25.0)
    assert Reference.parse("sine:0.5:20").warnings and not Reference.parse("smooth-sine:0.5:20").warnings
    sm = Reference.parse("smooth-sine:0.5:20:90:5", 4.0).samples(TS)
    assert sm[0] == 0.0  # the fade-in covers the offset too: starts at rest at 0


def test_csv_reference_and_every_error_names_the_forms(tmp_path):
    x = 5 * np.sin(np.linspace(0, 3, 2000))
    (tmp_path / "r.csv").write_text("pos_mm\n" + "\n".join(repr(float(v)) for v in x))
    ref = parse_reference("csv:r.csv:pos_mm", 2.0, ts=TS, base_dir=str(tmp_path))
    assert isinstance(ref, SampledReference) and np.array_equal(ref.samples(TS), x)
    with pytest.raises(SignalError, match="holds 2000 samples, the trial has 3000"):
        parse_reference("csv:r.csv", 3.0, ts=TS, base_dir=str(tmp_path))
    with pytest.raises(SignalError) as ei:
        Reference.parse("square:1:2")
    for form in REFERENCE_FORMS:
        assert form in str(ei.value)


def test_config_schedule_with_every_form_and_the_failing_entry_named(tmp_path):
    np.savetxt(tmp_path / "r.csv", np.zeros(1000))
    raw = {"rig": {"preset": "voice-coil"}, "law": {"type": "plant-inversion"},
           "task": {"duration_s": 1.0, "schedule": [
               {"reference": "p2p:20:0.3:0.2", "trials": 1}, {"reference": "multisine:0.5:5,2:2", "trials": 1},
               {"reference": "triangle:1:10:0:2", "trials": 1}, {"reference": "csv:r.csv", "trials": 1}]}}
    cfg = parse_config(raw, str(tmp_path / "cfg.toml"))
    assert [r.label for r, _ in cfg.schedule.segments][-1] == "csv:r.csv"
    raw["task"]["schedule"][2]["reference"] = "p2p:20:0.3"
    with pytest.raises(NnilcError, match=r"task.schedule\[2\].reference.*p2p:STROKE_MM:MOVE_S:DWELL_S"):
        parse_config(raw, str(tmp_path / "cfg.toml"))
