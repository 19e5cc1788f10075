"""Packaging: what ``pip install sb3-symvd`` without extras gives, and the zoo YAML as package data.

The modules of every extra are hidden in a fresh interpreter (``sys.modules[name] = None``, which makes importing
them fail as if they were not installed). ``scripts/check_bare_wheel.sh`` (a step of ``.ci/run``) checks the same
against a real wheel installed without extras into a fresh virtual environment.
"""

from __future__ import annotations

import configparser
import functools
import json
import os
import re
import subprocess
import sys
import zipfile
from importlib.metadata import packages_distributions, version
from importlib.resources import files
from pathlib import Path

import pytest

import sb3_symvd
from sb3_symvd.zoo.config_files import PRESETS, default_config
from sb3_symvd.zoo.make_configs import rendered_files
from sb3_symvd.zoo.registry import ZOO_ALGO_CONFIGURATIONS

REPO = Path(__file__).resolve().parents[1]
SETUP_CFG = configparser.ConfigParser()
SETUP_CFG.read(REPO / "setup.cfg")
#: Extras of the package's features (``test`` only runs the test suite).
FEATURE_EXTRAS = ("zoo", "experiments", "bench", "vla")
INSTALL_LINE = re.compile(r"pip install 'sb3-symvd\[(\w+)\]'")


def extra_requirements() -> dict[str, list[str]]:
    """Extra -> the distribution names it installs, from setup.cfg."""
    section = SETUP_CFG["options.extras_require"]
    return {
        extra: [re.split(r"[<>=!~\[; ]", line.strip())[0] for line in section[extra].splitlines() if line.strip()]
        for extra in section
    }


def _normalise(distribution: str) -> str:
    return re.sub(r"[-_.]+", "-", distribution).lower()


@functools.cache
def optional_modules() -> dict[str, set[str]]:
    """Top-level module -> the extras that install it, for every distribution of the feature extras."""
    modules_of: dict[str, set[str]] = {}
    for module, distributions in packages_distributions().items():
        for distribution in distributions:
            modules_of.setdefault(_normalise(distribution), set()).add(module)
    found = {}
    for extra in FEATURE_EXTRAS:
        for distribution in extra_requirements()[extra]:
            # not installed here: its import name is (by convention) the distribution name
            for module in modules_of.get(_normalise(distribution), {distribution.replace("-", "_")}):
                if not module.startswith("_"):
                    found.setdefault(module, set()).add(extra)
    return found


def run_without_extras(code: str, *args: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter in which every module of the feature extras is missing."""
    hide = f"import sys\nfor _name in {sorted(optional_modules())!r}:\n    sys.modules[_name] = None\n"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", hide + code, *args], capture_output=True, text=True, timeout=300, cwd=REPO, env=env
    )


def assert_names_its_extra(message: str, module: str) -> None:
    """``message`` says ``pip install 'sb3-symvd[extra]'`` for the extra that really installs ``module``."""
    match = INSTALL_LINE.search(message)
    assert match, f"no install line in {message!r}"
    assert match.group(1) in optional_modules().get(module, ()), f"{module} is not in that extra: {message}"


def test_optional_modules_cover_the_extras():
    modules = optional_modules()
    for module in ("json_numpy", "requests", "pyarrow", "transformers", "rl_zoo3", "tensorboard", "ray"):
        assert module in modules, f"{module} is in no feature extra of setup.cfg"
    assert "pybullet" not in modules and "torch" not in modules  # base requirements


#: What the probe calls (without the extras), with the module whose absence each call must report.
FEATURE_CALLS = {
    "requests": "from sb3_symvd.teachers import VLAClient; VLAClient('http://127.0.0.1:9')",
    "json_numpy": "from sb3_symvd.teachers import ActServer; ActServer(lambda body: None)",
    # fails before collecting any episode: teacher and env are never touched
    "pyarrow": "from sb3_symvd.teachers.export import export_lerobot; export_lerobot(None, None, 'unused')",
    "rl_zoo3": "from sb3_symvd.zoo import register; register()",
    "tensorboard": "from sb3_symvd.experiments.cli import main; main(['run', '--out', 'unused'])",
}

#: Runs without the extras, in this order: ``import sb3_symvd``, the feature calls, the zoo CLI (``--help`` and a
#: run), an import of every module, one env made; prints a JSON line. pybullet's banner is printed by its import.
PROBE = """
import contextlib, importlib, io, json, pkgutil, runpy
import gymnasium as gym
import sb3_symvd
from sb3_symvd.extras import MissingExtraError
result = {"pybullet_on_import": "pybullet" in sys.modules, "registered": "symvd/BlockReaching-v0" in gym.registry}
print("IMPORTED", flush=True)
result["features"] = {}
for module, call in json.loads(sys.argv[1]).items():
    try:
        exec(call)
        result["features"][module] = "no error"
    except MissingExtraError as error:
        result["features"][module] = str(error)
result["zoo_cli"] = {}
for name, argv in {"help": ["train", "--help"], "run": ["train", "--algo", "symvd_sac", "--env", "x"]}.items():
    out, err, code = io.StringIO(), io.StringIO(), 0
    sys.argv = ["sb3_symvd.zoo", *argv]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            runpy.run_module("sb3_symvd.zoo", run_name="__main__", alter_sys=True)
        except SystemExit as exit:  # sys.exit("message") prints the message and exits with 1
            code = exit.code if isinstance(exit.code, int) else 1
            err.write("" if isinstance(exit.code, int) else str(exit.code))
    result["zoo_cli"][name] = {"code": code, "stdout": out.getvalue(), "stderr": err.getvalue()}
result["failed"], result["missing_extra"] = {}, {}
for info in pkgutil.walk_packages(sb3_symvd.__path__, "sb3_symvd."):
    if info.name.endswith(".__main__"):
        continue
    try:
        importlib.import_module(info.name)
    except MissingExtraError as error:
        result["missing_extra"][info.name] = str(error)
    except Exception as error:
        result["failed"][info.name] = f"{type(error).__name__}: {error}"
env = gym.make("symvd/BlockReaching-v0", obs_size=32)
env.reset(seed=0)
env.close()
print(json.dumps(result))
"""


@pytest.fixture(scope="module")
def probe() -> tuple[dict, str, str]:
    """(the probe's result, what it printed before and after ``import sb3_symvd`` returned)."""
    process = run_without_extras(PROBE, json.dumps(FEATURE_CALLS))
    assert process.returncode == 0, process.stderr
    before, after = process.stdout.split("IMPORTED\n")
    return json.loads(after.strip().splitlines()[-1]), before, after + process.stderr


def test_every_module_imports_without_extras(probe):
    result, _, _ = probe
    assert result["failed"] == {}
    # only the module that subclasses rl-zoo3's ExperimentManager cannot exist without it, and says so
    assert list(result["missing_extra"]) == ["sb3_symvd.zoo.experiment"]
    assert_names_its_extra(result["missing_extra"]["sb3_symvd.zoo.experiment"], "rl_zoo3")


@pytest.mark.parametrize("module", FEATURE_CALLS)
def test_a_feature_without_its_extra_names_the_pip_install_line(probe, module):
    assert_names_its_extra(probe[0]["features"][module], module)


def test_zoo_cli_without_rl_zoo3(probe):
    """``--help`` lists the plugin's flags and names the extra (exit 0); a run stops with the extra (exit 2, the
    zoo's status for input refused before anything is built)."""
    helped, ran = probe[0]["zoo_cli"]["help"], probe[0]["zoo_cli"]["run"]
    assert helped["code"] == 0, helped
    assert "--preset" in helped["stdout"]
    assert_names_its_extra(helped["stdout"], "rl_zoo3")
    assert ran["code"] == 2, ran
    assert_names_its_extra(ran["stderr"], "rl_zoo3")


def test_pybullet_is_imported_when_an_env_is_made_not_on_import(probe):
    result, before, after = probe
    assert not result["pybullet_on_import"]
    assert result["registered"]  # the gymnasium ids exist all the same
    assert "pybullet build time" not in before  # pybullet's banner, printed by its import
    assert "pybullet build time" in after


def test_zoo_yaml_is_package_data():
    shipped = files("sb3_symvd") / "zoo_configs"
    folder = Path(str(shipped))
    expected = {path.relative_to(folder) for path in rendered_files(folder)}
    on_disk = {path.relative_to(folder) for path in folder.rglob("*.yml")}
    assert on_disk == expected
    for algo in ZOO_ALGO_CONFIGURATIONS:
        for preset in PRESETS:
            assert default_config(algo, preset).is_file()
    # setup.cfg's package_data patterns select exactly these files
    selected = set()
    for package, patterns in SETUP_CFG["options.package_data"].items():
        package_dir = REPO / package.replace(".", "/")
        for pattern in patterns.split():
            selected |= {path.relative_to(folder) for path in package_dir.glob(pattern) if path.suffix == ".yml"}
    assert selected == expected
    # the repository's top-level zoo_configs/ is the same folder
    assert (REPO / "zoo_configs").resolve() == (REPO / "sb3_symvd" / "zoo_configs").resolve()


def test_wheel_contents(tmp_path):
    """The wheel holds every module and the zoo YAML, nothing else of the repository."""
    tracked = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO, capture_output=True, text=True
    )
    if tracked.returncode != 0:
        pytest.skip("not a git checkout")
    source = tmp_path / "src"
    for name in tracked.stdout.splitlines():  # a copy, so no stale build/ of the checkout ends up in the wheel
        path = REPO / name
        if path.is_file() and not path.is_symlink():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            (source / name).write_bytes(path.read_bytes())
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", str(source), "-w", tmp_path],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert built.returncode == 0, built.stderr
    (wheel,) = tmp_path.glob("sb3_symvd-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    package_files = {name for name in tracked.stdout.splitlines() if name.startswith("sb3_symvd/")}
    assert package_files <= names
    assert {name.split("/")[0] for name in names} == {"sb3_symvd", f"sb3_symvd-{sb3_symvd.__version__}.dist-info"}
    assert not any("__pycache__" in name for name in names)


def test_installed_version_is_the_package_version():
    assert version("sb3-symvd") == sb3_symvd.__version__


def test_the_floors_check_pins_exactly_the_floors_of_setup_cfg():
    """``scripts/floors.txt`` (what ``scripts/check_floors.sh`` installs) pins every ``>=`` floor of the base
    requirements and the zoo extra at its floor (torch excepted: the check installs the CPU build)."""
    requirements = [
        line.strip()
        for section in (SETUP_CFG["options"]["install_requires"], SETUP_CFG["options.extras_require"]["zoo"])
        for line in section.splitlines()
        if ">=" in line
    ]
    floors = {_normalise(line.split(">=")[0]): line.split(">=")[1].split(",")[0] for line in requirements}
    floors.pop("torch")
    pins = (REPO / "scripts" / "floors.txt").read_text().splitlines()
    pinned = {_normalise(name): version for name, version in (p.split("==") for p in pins if p and p[0].isalpha())}
    assert pinned == floors
