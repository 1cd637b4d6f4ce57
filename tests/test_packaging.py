"""Packaging: the sdist and wheel build offline and pass ``twine check``; the installed wheel runs
outside the checkout and installs no top-level package but ``nnilc_opt``; the core runs without torch.

The wheel is built (``python -m build --no-isolation``, sdist then wheel from the sdist) from a copy
of the source tree, so the checkout is left untouched, and installed with ``pip --no-deps --no-index``
into a temporary venv that reuses this environment's dependencies through a ``.pth`` file: no
network is needed.
"""

from __future__ import annotations

import email.parser
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPROCESS_TIMEOUT_S = 600


def _run(cmd, cwd, env=None, check=True):
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True,
                       timeout=SUBPROCESS_TIMEOUT_S)
    if check and p.returncode != 0:
        raise AssertionError(f"{cmd} failed ({p.returncode}):\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}")
    return p


def _clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "NNILC_OPT_DATA_DIR")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> dict:
    """Build the sdist and the wheel from a copy of the source tree."""
    src = tmp_path_factory.mktemp("src")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("nnilc_opt", "studies", "examples"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", out, src], cwd=src)
    wheels, sdists = sorted(out.glob("*.whl")), sorted(out.glob("*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1, sorted(p.name for p in out.iterdir())
    return {"wheel": wheels[0], "sdist": sdists[0], "src": src}


def test_twine_check_passes_on_sdist_and_wheel(dist):
    p = _run([sys.executable, "-m", "twine", "check", "--strict", dist["wheel"], dist["sdist"]], cwd=dist["src"])
    assert p.stdout.count("PASSED") == 2, p.stdout


def test_wheel_installs_only_the_nnilc_opt_package(dist):
    with zipfile.ZipFile(dist["wheel"]) as z:
        names = z.namelist()
        info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/RECORD"))
        record = z.read(f"{info}/RECORD").decode().splitlines()
        top_level = z.read(f"{info}/top_level.txt").decode().split()
    tops = {line.split(",")[0].split("/")[0] for line in record if line.strip()}
    assert tops == {"nnilc_opt", info}, tops
    assert top_level == ["nnilc_opt"]
    # every sub-package of the source tree ships (pyproject.toml lists them by hand)
    for init in (ROOT / "nnilc_opt").rglob("__init__.py"):
        if "__pycache__" in init.parts:
            continue
        rel = init.relative_to(ROOT).as_posix()
        assert rel in names, f"{rel} is missing from the wheel: add its package to [tool.setuptools] packages"
    # the studies as nnilc_opt.studies, the example configurations as package data
    for f in (ROOT / "studies").glob("*.py"):
        assert f"nnilc_opt/studies/{f.name}" in names, f.name
    tomls = sorted((ROOT / "examples").rglob("*.toml"))
    assert tomls
    for f in tomls:
        rel = f.relative_to(ROOT / "examples").as_posix()
        assert f"nnilc_opt/examples/{rel}" in names, rel
    assert not any(n.startswith(("studies/", "examples/", "tests/")) for n in names)


def test_wheel_metadata_makes_torch_an_optional_extra(dist):
    with zipfile.ZipFile(dist["wheel"]) as z:
        info = next(n.split("/")[0] for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        meta = email.parser.Parser().parsestr(z.read(f"{info}/METADATA").decode())
    reqs = meta.get_all("Requires-Dist")
    torch = [r for r in reqs if r.split(";")[0].strip().startswith("torch")]
    assert torch == ['torch==2.13.0; extra == "nn"'], torch
    core = [r for r in reqs if "extra ==" not in r]
    assert core and not any(r.startswith("torch") for r in core)
    assert {"nn", "test"} <= set(meta.get_all("Provides-Extra"))
    assert meta["Name"] == "nnilc_opt" and meta["Version"]


def test_sdist_holds_the_studies_and_examples_where_the_repository_keeps_them(dist):
    with tarfile.open(dist["sdist"]) as t:
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    assert "pyproject.toml" in names and "studies/fig5_single_task.py" in names
    assert "examples/paper_single_task.toml" in names and "nnilc_opt/reproduce.py" in names


@pytest.fixture(scope="module")
def installed(dist, tmp_path_factory) -> Path:
    """A venv holding only the wheel; this environment's site-packages supply the dependencies."""
    venv = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=venv)
    py = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "--quiet",
          dist["wheel"]], cwd=venv, env=_clean_env())
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=venv).stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    # added after the install, so pip saw only the wheel; the editable finder of this environment is
    # not activated (.pth files of a directory named in a .pth are not processed)
    (site / "_nnilc_test_deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    return venv


def test_installed_wheel_runs_help_and_a_study_from_another_folder(installed, tmp_path):
    exe = installed / "bin" / "nnilc-opt"
    env = _clean_env(NNILC_OPT_DATA_DIR=str(tmp_path / "no-data-here"))
    where = _run([installed / "bin" / "python", "-c",
                  "import nnilc_opt, nnilc_opt.studies, nnilc_opt.resources as r;"
                  "print(nnilc_opt.__file__); print(nnilc_opt.studies.__file__); print(r.example_path('paper_single_task.toml'));"
                  "print(r.checkout_root())"], cwd=tmp_path, env=env).stdout.split()
    for p in where[:3]:
        assert Path(p).is_relative_to(installed), where
    assert where[3] == "None"
    h = _run([exe, "--help"], cwd=tmp_path, env=env)
    for cmd in ("reproduce", "check", "run", "simulate"):
        assert cmd in h.stdout
    p = _run([exe, "reproduce", "--quick", "--only", "fig5", "--out", "res"], cwd=tmp_path, env=env)
    m = json.loads((tmp_path / "res" / "metrics.json").read_text())
    assert m["fig5"]["reproduced"] is True and len(m["fig5"]["mse_mm2"]) == 8, m["fig5"]
    assert (tmp_path / "res" / "fig5_single_task.png").stat().st_size > 5000
    # the measured EMPS log does not ship: one-line reason, no traceback
    p = _run([exe, "reproduce", "--quick", "--only", "emps", "--out", "res_emps"], cwd=tmp_path, env=env)
    assert "Traceback" not in p.stderr
    m = json.loads((tmp_path / "res_emps" / "metrics.json").read_text())
    reason = m["emps"]["skipped"]
    assert "NNILC_OPT_DATA_DIR" in reason and "\n" not in reason
    assert "| skipped |" in (tmp_path / "res_emps" / "REPORT.md").read_text()


def test_data_dir_comes_from_the_environment_variable(monkeypatch, tmp_path):
    from nnilc_opt import resources

    monkeypatch.setenv("NNILC_OPT_DATA_DIR", str(tmp_path))
    assert resources.data_dir() == tmp_path
    path, reason = resources.data_file("emps", "DATA_EMPS.mat")
    assert path is None and str(tmp_path) in reason and "NNILC_OPT_DATA_DIR" in reason
    (tmp_path / "emps").mkdir()
    (tmp_path / "emps" / "DATA_EMPS.mat").write_bytes(b"x")
    assert resources.data_file("emps", "DATA_EMPS.mat") == (tmp_path / "emps" / "DATA_EMPS.mat", "")
    monkeypatch.delenv("NNILC_OPT_DATA_DIR")
    if resources.checkout_root() is not None:
        assert resources.data_dir() == ROOT.parent / "shared" / "data"


def test_checkout_install_maps_studies_and_examples_into_the_package():
    """``pip install -e .`` (what ``make test`` does): the mapped packages resolve to the repository's folders."""
    import importlib.resources
    import importlib.util

    import nnilc_opt.studies

    assert Path(nnilc_opt.studies.__file__).resolve() == ROOT / "studies" / "__init__.py"
    assert Path(str(importlib.resources.files("nnilc_opt.examples"))).resolve() == ROOT / "examples"
    assert importlib.util.find_spec("nnilc_opt.studies.fig5_single_task") is not None
    from nnilc_opt.reproduce import STUDIES

    for name in STUDIES:
        assert (ROOT / "studies" / f"{name}.py").is_file(), name


def test_unknown_example_is_a_config_error_naming_the_choices():
    from nnilc_opt.errors import ConfigError
    from nnilc_opt.resources import example_path

    with pytest.raises(ConfigError, match="paper_single_task.toml"):
        example_path("no_such_example.toml")


BLOCK_TORCH = textwrap.dedent("""
    import sys

    class _BlockTorch:
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ModuleNotFoundError(f"No module named {name!r} (blocked by tests/test_packaging.py)", name=name)
            return None

    sys.meta_path.insert(0, _BlockTorch())
""")


@pytest.fixture()
def no_torch_env(tmp_path) -> dict:
    d = tmp_path / "block"
    d.mkdir()
    (d / "sitecustomize.py").write_text(BLOCK_TORCH)
    return _clean_env(PYTHONPATH=str(d))


HEAVY = ("torch", "cvxpy", "casadi", "osqp", "control", "matplotlib", "piqp", "clarabel", "h5py")


@pytest.mark.parametrize("module", ["nnilc_opt.laws", "nnilc_opt.stability", "nnilc_opt.rig", "nnilc_opt.cli"])
def test_importing_the_core_loads_no_solver_plotting_or_nn_package(module, tmp_path):
    """The laws, the stability check, the rig tools and the CLI import the heavy packages only when used."""
    # scipy.signal (with scipy.stats) and scipy.optimize cost 0.5 s of the 0.85 s import of the laws
    # and the stability check: they are imported where they are used
    heavy = HEAVY + (("scipy.signal", "scipy.optimize") if module in ("nnilc_opt.laws", "nnilc_opt.stability") else ())
    code = f"import sys, {module}; print(','.join(m for m in {heavy!r} if m in sys.modules))"
    assert _run([sys.executable, "-c", code], cwd=tmp_path, env=_clean_env()).stdout.strip() == ""


def test_core_imports_and_checks_without_torch(no_torch_env, tmp_path):
    code = ("import sys, importlib\n"
            "import nnilc_opt.laws, nnilc_opt.stability, nnilc_opt.rig, nnilc_opt.cli, nnilc_opt.reproduce\n"
            "assert 'torch' not in sys.modules\n"
            "try:\n    import torch\nexcept ImportError:\n    print('torch-blocked')\n")
    p = _run([sys.executable, "-c", code], cwd=tmp_path, env=no_torch_env)
    assert p.stdout.strip() == "torch-blocked", p.stdout
    p = _run([sys.executable, "-m", "nnilc_opt.cli", "check", ROOT / "examples" / "plant_inversion.toml", "--json"],
             cwd=tmp_path, env=no_torch_env)
    doc = json.loads(p.stdout)
    assert doc["verdict"] and doc["spectral_radius"] is not None


def test_nn_seeding_without_torch_fails_with_one_line_naming_the_extra(no_torch_env, tmp_path):
    p = _run([sys.executable, "-m", "nnilc_opt.cli", "run", ROOT / "examples" / "multi_task_nn.toml", "--out", "o",
              "--quiet"], cwd=tmp_path, env=no_torch_env, check=False)
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install nnilc_opt[nn]" in lines[0], p.stderr
    # importing nnilc_opt.nn needs no torch (seeding without a network's prediction works); training,
    # loading or evaluating a network raises the one-line error
    code = ("import sys\nfrom nnilc_opt.errors import MissingExtraError\nimport nnilc_opt.nn\n"
            "assert 'torch' not in sys.modules\n"
            "try:\n    nnilc_opt.nn.require_torch()\nexcept MissingExtraError as e:\n    print('one-line' if '\\n' not in str(e) else 'multi')\n")
    assert _run([sys.executable, "-c", code], cwd=tmp_path, env=no_torch_env).stdout.strip() == "one-line"
    # the reproduction skips the NN study with that reason instead of stopping
    p = _run([sys.executable, "-m", "nnilc_opt.cli", "reproduce", "--quick", "--only", "fig10", "--out", "r"],
             cwd=tmp_path, env=no_torch_env)
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert "pip install nnilc_opt[nn]" in m["fig10_nn_augmented"]["skipped"]
