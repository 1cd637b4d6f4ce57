"""The configuration schema (``nnilc_opt.config.schema`` / ``tables``): one source for parsing, the law
registry and the documented defaults.

The error messages themselves are pinned by ``tests/test_config_validation.py`` (through the CLI);
here: the schema's own behaviour, the registry derived from it, documented defaults against the
defaults the code really uses, and the typed ``[stability]`` settings that ``nnilc-opt check`` reads.
"""

from __future__ import annotations

import dataclasses

import pytest

from nnilc_opt import config as C
from nnilc_opt.config.schema import Key, Table, doc_number, register_table, registered_tables
from nnilc_opt.config.tables import LAWS, Q_TABLES, STABILITY, UNCERTAINTY
from nnilc_opt.errors import ConfigError

TASK = {"reference": "sine:0.5:20", "trials": 2, "duration_s": 1.0}


def test_law_registry_is_the_one_source():
    assert C.LAW_TYPES == tuple(LAWS) == ("plant-inversion", "noilc", "constrained-noilc", "pd-type", "gradient")
    assert C.LAW_WORKSPACE_BYTES_PER_SAMPLE == {k: e.workspace_bytes_per_sample for k, e in LAWS.items()}
    assert C.N_MAX == C.MEMORY_BUDGET_BYTES // (8 * C.TRIAL_CHANNELS + 4096) == 516_222
    for name, entry in LAWS.items():
        law = C.build_law({"type": name, **({"kp": 0.5} if name == "pd-type" else {})}, 1e-3)
        assert type(law) is entry.cls and law.name == name
        fields = {f.name for f in dataclasses.fields(entry.cls)}
        assert entry.table.allowed() <= fields, (name, entry.table.allowed() - fields)


def _literal(text: str):
    """A documented default that is a plain TOML literal (number or quoted string), else None."""
    t = text.strip()
    if t.startswith('`"') and t.endswith('"`'):
        return t[2:-2]
    try:
        return float(t)
    except ValueError:
        return None


def test_documented_law_defaults_are_the_classes_defaults():
    checked = 0
    for name, entry in LAWS.items():
        fields = {f.name: f.default for f in dataclasses.fields(entry.cls)}
        for key in entry.table.keys:
            lit = _literal(key.default_doc())
            if lit is None:
                continue
            checked += 1
            assert fields[key.name] == lit, (name, key.name, key.default_doc(), fields[key.name])
    assert checked >= 18


def test_plant_inversion_default_q_is_documented_as_what_it_is():
    law = C.build_law({"type": "plant-inversion"}, 1e-3)
    assert law.q == "default"  # the law's default_q: 4th-order 70 Hz zero-phase Butterworth
    assert "70 Hz" in LAWS["plant-inversion"].table["q"].default
    assert C.build_law({"type": "plant-inversion", "q": {"type": "none"}}, 1e-3).q is None


def test_uncertainty_defaults_are_the_uncertainty_sets():
    from nnilc_opt.stability import UncertaintySet

    ref = UncertaintySet()
    for key in UNCERTAINTY.keys:
        assert key.value is not C.values.MISSING, key.name
        assert getattr(ref, key.name) == key.value, key.name
    assert set(f.name for f in dataclasses.fields(UncertaintySet)) == UNCERTAINTY.allowed()


def test_key_parse_uses_the_getters_messages():
    k = Key("order", "int", 1, 12)
    assert k.parse(4, "law.q.order") == 4
    with pytest.raises(ConfigError, match=r"^law\.q\.order: expected an integer in \[1, 12\], got 4\.0 \(a float\) "
                                          r"\(write it without a decimal point\)$"):
        k.parse(4.0, "law.q.order")
    seed = Key("seed", "int", 0, 2**32, hi_open=True)
    assert seed.type_doc() == "integer in [0, 2³²)"
    with pytest.raises(ConfigError, match=r"expected an integer in \[0, 4294967295\], got 4294967296"):
        seed.parse(2**32, "seed")
    fc = Key("cutoff_hz", "float", 0.0, "1/(2 ts)", lo_open=True, hi_open=True, unit="Hz")
    assert fc.type_doc() == "number in (0, 1/(2 ts)) Hz"
    with pytest.raises(ConfigError, match="must be given"):
        fc.parse(70.0, "q.cutoff_hz")
    with pytest.raises(ConfigError, match=r"expected a finite number in \(0, 500\) Hz, got 500"):
        fc.parse(500, "q.cutoff_hz", hi=500.0)
    with pytest.raises(ConfigError, match="parsed by its table's builder"):
        Key("q", "custom").parse({}, "law.q")


def test_schema_declarations_are_checked():
    with pytest.raises(ConfigError, match="kind"):
        Key("x", "integer")
    with pytest.raises(ConfigError, match="choices"):
        Key("x", "int", choices=("a",))
    with pytest.raises(ConfigError, match="sub"):
        Key("x", "table")
    with pytest.raises(ConfigError, match="twice"):
        Table("t", (Key("a", "int"), Key("a", "float")))


def test_table_docs_derive_the_type_column_and_merge_alike_rows():
    t = Table("t", (Key("v_min", "float", unit="V", meaning="limits"), Key("v_max", "float", unit="V", meaning="limits"),
                    Key("n", "int", 1, 10, value=3), Key("sub", "table", sub=Table("t.sub", (Key("a", "bool"),)))))
    assert t.markdown().splitlines() == [
        "| key | type | default | meaning |", "|---|---|---|---|",
        "| `v_min`, `v_max` | number, V | — | limits |",
        "| `n` | integer in [1, 10] | 3 |  |",
        "| `sub.a` | boolean | — |  |"]
    assert t.all_names() == {"v_min", "v_max", "n", "sub", "a"}
    assert doc_number(2**20) == "2²⁰" and doc_number(1000) == "1000" and doc_number(0.5) == "0.5"


def test_register_table_refuses_a_different_table_under_a_taken_name():
    t = Table("test-only", (Key("a", "int"),))
    assert register_table(t) is t and register_table(t) is t
    with pytest.raises(ConfigError, match="already registered"):
        register_table(Table("test-only", (Key("b", "int"),)))
    assert registered_tables()["test-only"] is t


def test_stability_table_is_typed_on_the_run_config():
    cfg = C.parse_config({"task": TASK, "law": {"type": "noilc"},
                          "stability": {"N": 500, "uncertainty": {"gain": 0, "M": 0.5, "seed": 7}}})
    st = cfg.stability
    assert isinstance(st, C.StabilitySettings) and st.N == 500
    assert st.uncertainty == {"gain": 0.0, "M": 0.5, "seed": 7} and isinstance(st.uncertainty["gain"], float)
    assert C.parse_config({"task": TASK, "law": {"type": "noilc"}}).stability == C.StabilitySettings()


def test_stability_settings_validate_themselves():
    with pytest.raises(ConfigError, match=r"^stability\.N: expected an integer in \[2, 516222\], got 1 "):
        C.StabilitySettings(N=1)
    with pytest.raises(ConfigError, match=r"^stability\.uncertainty: unknown key\(s\) \['Mass'\]"):
        C.StabilitySettings(uncertainty={"Mass": 0.1})
    with pytest.raises(ConfigError, match=r"grid has 11\^4 × 1 delays = 14641 members"):
        C.StabilitySettings(uncertainty={"grid_points": 11})
    st = C.StabilitySettings(N=100, uncertainty={"M": 0, "method": "montecarlo", "n": 3})
    assert st.uncertainty == {"M": 0.0, "method": "montecarlo", "n": 3} and isinstance(st.uncertainty["M"], float)


def test_check_config_reads_the_typed_stability_settings():
    from nnilc_opt.cli.check import check_config

    cfg = C.parse_config({"law": {"type": "plant-inversion"},
                          "stability": {"N": 300, "uncertainty": {"method": "montecarlo", "n": 2, "seed": 3,
                                                                  "max_delay": 0}}})
    report = check_config(cfg)
    assert report.N == 300 and report.robust is not None and report.robust.n_members == 3  # 2 draws + nominal
    assert check_config(cfg, N=200, robust=False).N == 200
    assert check_config(cfg.with_(stability=C.StabilitySettings())).N == 6000


def test_q_tables_cover_every_q_type():
    assert tuple(Q_TABLES) == ("butterworth", "paper-eq20", "coefficients", "none")
    assert STABILITY["N"].hi == C.N_MAX


def test_nn_table_is_registered_and_its_defaults_are_the_settings():
    from nnilc_opt.nn.settings import NNSettings
    from nnilc_opt.nn.table import NN, PRESET_NAMES
    from nnilc_opt.nn.workflow import PRESETS, _KEYS

    assert registered_tables()["nn"] is NN and NN.allowed() == _KEYS and tuple(PRESETS) == PRESET_NAMES
    ref = NNSettings()
    checked = 0
    for key in NN.keys:
        lit = _literal(key.default_doc())
        if lit is not None and hasattr(ref, key.name):
            checked += 1
            assert getattr(ref, key.name) == lit, (key.name, key.default_doc(), getattr(ref, key.name))
    assert checked >= 8
