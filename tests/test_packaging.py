"""Packaging: the core needs no extra, a missing extra is named in one line, and the built wheel
carries the weights, model card and configs that `acvstereo demo` needs outside the repository."""
from __future__ import annotations

import fnmatch
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from acvstereo.extras import EXTRAS

from conftest import REPO_ROOT

PYPROJECT = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())
# Every extra's modules and the test tools of the dev extra.
OPTIONAL_MODULES = sorted({m for modules in EXTRAS.values() for m in modules} | {"gradio_client", "selenium"})


def _python(script: str, *args: str, cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", script, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


def _requirement_name(requirement: str) -> str:
    return re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.-]+", requirement).group(0)).lower()


def test_dependencies_are_ranges_and_the_extras_match_the_library():
    project = PYPROJECT["project"]
    for requirement in project["dependencies"]:
        assert ">=" in requirement and not re.search(r"==|<|~=", requirement), requirement
    extras = project["optional-dependencies"]
    for extra, modules in EXTRAS.items():
        assert sorted(map(_requirement_name, extras[extra])) == sorted(modules), extra
    assert extras["all"] == [f"acvstereo[{','.join(EXTRAS)}]"]
    pinned = {_requirement_name(line) for line in (REPO_ROOT / "constraints.txt").read_text().splitlines()
              if line and not line.startswith("#")}
    every = project["dependencies"] + [r for rs in extras.values() for r in rs if not r.startswith("acvstereo")]
    assert {_requirement_name(r) for r in every} <= pinned


CORE = """
import json, sys
import numpy as np
from PIL import Image
import acvstereo
from acvstereo.cli import main

acvstereo.StereoMatcher()
rng = np.random.default_rng(0)
right = (rng.random((48, 96, 3)) * 255).astype(np.uint8)
Image.fromarray(np.roll(right, 4, axis=1)).save("left.png")
Image.fromarray(right).save("right.png")
code = main(["predict", "left.png", "right.png", "-o", "out", "--pfm"])
loaded = sorted({name.split(".")[0] for name in sys.modules} & set(sys.argv[1:]))
print(json.dumps({"code": code, "loaded": loaded}))
"""


def test_core_import_matcher_and_predict_need_no_extra(tmp_path):
    run = _python(CORE, *OPTIONAL_MODULES, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.splitlines()[-1])
    assert result == {"code": 0, "loaded": []}
    assert (tmp_path / "out" / "left.pfm").is_file()


# (case, the module made missing, command line, extra): each runs in one interpreter, in this order.
MISSING = [
    ("export", "onnx", ["export", "onnx", "-o", "graph.onnx"], "export"),
    ("predict-onnxruntime", "onnxruntime",
     ["predict", "pair.png", "pair.png", "-o", "out", "--backend", "onnxruntime", "--onnx", "graph.onnx"], "export"),
    ("benchmark-onnxruntime", "onnxscript",
     ["benchmark", "--model", "fast_acvnet", "--backend", "onnxruntime", "--json", "bench.json"], "export"),
    ("train", "tensorboard", ["train", "--config", "synthetic_fast_acvnet"], "train"),
    ("serve", "gradio", ["serve", "--port", "65000"], "web"),
]

SIMULATE = """
import contextlib, io, json, sys
import numpy as np
from PIL import Image
from acvstereo.cli import main

Image.fromarray(np.zeros((32, 64, 3), np.uint8)).save("pair.png")
results = {}
for case, module, argv in json.loads(sys.argv[1]):
    saved = sys.modules.get(module)
    sys.modules[module] = None  # what `import module` of an uninstalled module sees
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        code = main(argv)
    results[case] = [code, stderr.getvalue()]
    sys.modules.pop(module)
    if saved is not None:
        sys.modules[module] = saved
print(json.dumps(results))
"""


@pytest.fixture(scope="module")
def missing_extra_runs(tmp_path_factory) -> dict[str, list]:
    cases = json.dumps([[case, module, argv] for case, module, argv, _ in MISSING])
    run = _python(SIMULATE, cases, cwd=tmp_path_factory.mktemp("missing"))
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.splitlines()[-1])


@pytest.mark.parametrize("case,module,argv,extra", MISSING, ids=[case[0] for case in MISSING])
def test_a_missing_extra_is_one_line_naming_it_and_status_2(missing_extra_runs, case, module, argv, extra):
    code, stderr = missing_extra_runs[case]
    assert code == 2
    assert len(stderr.splitlines()) == 1, stderr
    assert f"needs the {extra} extra" in stderr and stderr.rstrip().endswith(f"pip install 'acvstereo[{extra}]'")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel `pip wheel` builds from a copy of the project (the tree itself stays untouched)."""
    source = tmp_path_factory.mktemp("source")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO_ROOT / name, source)
    shutil.copytree(REPO_ROOT / "src", source / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    dist = tmp_path_factory.mktemp("dist")
    # The build runs in this environment's setuptools: no download, the version CI pins.
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "--disable-pip-version-check", str(source), "-w", str(dist)],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    (path,) = dist.glob("acvstereo-*.whl")
    return path


def test_wheel_holds_the_weights_model_card_and_configs(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    patterns = PYPROJECT["tool"]["setuptools"]["package-data"]["acvstereo"]
    package = REPO_ROOT / "src" / "acvstereo"
    for pattern in patterns:
        shipped = {f"acvstereo/{p.relative_to(package).as_posix()}" for p in package.glob(pattern)}
        assert shipped, f"no file matches {pattern}"
        assert shipped <= names, sorted(shipped - names)
    assert {"acvstereo/weights/fast_acvnet.safetensors", "acvstereo/weights/fast_acvnet.md"} <= names
    assert any(fnmatch.fnmatch(n, "acvstereo-*.dist-info/entry_points.txt") for n in names)


DEMO = """
import sys
import acvstereo
from acvstereo.cli import main

assert acvstereo.__file__.startswith(sys.argv[1]), acvstereo.__file__
sys.exit(main(["demo", "--out", "demo", "--scale", "0.25", "--json", "scores.json"]))
"""


def test_demo_runs_from_the_installed_wheel_outside_the_repository(wheel, tmp_path):
    target = tmp_path / "site"
    install = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--disable-pip-version-check",
                              "--target", str(target), str(wheel)], capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr
    # Ahead of the editable install's path: acvstereo (and its weights) come from the wheel.
    env = {**os.environ, "PYTHONPATH": str(target)}
    work = tmp_path / "elsewhere"
    work.mkdir()
    run = _python(DEMO, str(target), cwd=work, env=env)
    assert run.returncode == 0, run.stderr
    assert json.loads((work / "scores.json").read_text())["epe"] > 0
    assert (work / "demo" / "figure.png").stat().st_size > 0
