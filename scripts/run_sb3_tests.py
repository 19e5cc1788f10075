"""Stable-Baselines3's own tests with every SAC case repeated for SymVDSAC: the drop-in check of issue 10.

    python scripts/run_sb3_tests.py                       # the SB3 test files that use SAC
    python scripts/run_sb3_tests.py --files test_cnn.py test_save_load.py --failures-file /tmp/failures.txt

The tests are never copied into this repository: the source distribution of the *installed* SB3 version is fetched
at run time (``pip download --no-deps --no-binary :all: stable-baselines3==<installed>``) into a cache folder and
its ``tests/`` (with the ``pyproject.toml`` that configures them) extracted there. Then pytest runs them up to three
times, with this file as a plugin (``-p run_sb3_tests``):

* ``sac``: SB3 as it is, keeping only the cases that use SAC (a parameter is ``SAC`` or the test's code names
  ``SAC``). The reference outcome of each case ("the SAC twin"); cached per test file, it depends only on the
  installed SB3 / torch / gymnasium (``--fresh-sac`` reruns it).
* ``symvd``: ``stable_baselines3.SAC`` is rebound to :class:`~sb3_symvd.SymVDSAC` before the test modules import it,
  so every ``SAC`` in them is SymVDSAC: the parametrize lists, ``model_class == SAC`` branches, ``SAC(...)`` calls and
  ``SAC.load``. The node ids stay those of the SAC run, which pairs each case with its twin.
* ``equi`` (the CNN cases of ``test_cnn.py`` and ``test_save_load.py``): as ``symvd``, with ``"CnnPolicy"`` meaning
  :class:`~sb3_symvd.EquiCnnPolicy` and SB3's ``FakeImageEnv`` made square with its side rounded down to a power of
  two (EquiCnnPolicy is exact on sides ``8 * 2**L``; 36 and 40 become 32).

A *twin failure* is a case that passes with SAC and does not pass with SymVDSAC (exit status 1 when there is any).
An EquiCnnPolicy case in :data:`KNOWN_DIFFERENCES` is reported apart, with its reason.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import types
from pathlib import Path
from typing import Any

MODES = ("sac", "symvd", "equi")
#: The SB3 test files with SAC cases (``grep -l SAC tests/*.py`` in SB3 2.x).
SAC_TEST_FILES = (
    "test_callbacks.py",
    "test_cnn.py",
    "test_custom_policy.py",
    "test_deterministic.py",
    "test_dict_env.py",
    "test_gae.py",
    "test_her.py",
    "test_identity.py",
    "test_n_step_replay.py",
    "test_predict.py",
    "test_run.py",
    "test_save_load.py",
    "test_sde.py",
    "test_spaces.py",
    "test_tensorboard.py",
    "test_train_eval_mode.py",
    "test_vec_normalize.py",
)
#: The files whose ``CnnPolicy`` cases are repeated with EquiCnnPolicy.
CNN_TEST_FILES = ("test_cnn.py", "test_save_load.py")
#: Cases that cannot match SAC's by design (a different default, a check EquiCnnPolicy must not make), with the
#: reason; reported apart from the twin failures.
KNOWN_DIFFERENCES: dict[str, dict[str, str]] = {
    "symvd": {
        "tests/test_gae.py::test_infinite_horizon[True-SAC]": (
            "asserts a learned value reached with SAC's default batch_size=256; SymVDSAC's default is the paper's "
            "batch_size=64, and SAC given batch_size=64 misses the same bound with the same value (52.536), while "
            "SymVDSAC given SAC's batch_size=256 matches SAC exactly (50.658)"
        ),
    },
    "equi": {
        "tests/test_cnn.py::test_image_like_input[True-SAC]": (
            "expects the AssertionError of SB3's NatureCNN for normalize_images=True on float images; EquiCnnPolicy "
            "has no such check (SB3 divides only uint8 images by 255), and adding one would refuse every saved "
            "EquiCnnPolicy model of float heightmaps (they store SB3's default normalize_images=True)"
        ),
    },
}
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "sb3-symvd" / "sb3-peer"
PASSED = "passed"


# ================================================================================================ pytest plugin
# Active only in the pytest processes this script starts (SB3_PEER_MODE set); harmless otherwise.
#: mode, the class the test modules see as ``SAC``, and the outcome of each case.
_PEER: dict[str, Any] = {}


def _referenced(code: types.CodeType, namespace: dict[str, Any], seen: set[int] | None = None) -> set[Any]:
    """Global names and constants used by ``code``, its nested functions and the module functions it calls."""
    seen = set() if seen is None else seen
    if id(code) in seen:
        return set()
    seen.add(id(code))
    found: set[Any] = set(code.co_names) | {c for c in code.co_consts if isinstance(c, str)}
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            found |= _referenced(const, namespace, seen)
    for name in code.co_names:
        helper = namespace.get(name)
        if isinstance(helper, types.FunctionType) and helper.__module__ == namespace.get("__name__"):
            found |= _referenced(helper.__code__, namespace, seen)
    return found


def _uses(item: Any, sac_class: type, mode: str) -> bool:
    """Whether a collected case exercises SAC (and, in ``equi`` mode, SB3's ``CnnPolicy``): a case parametrized
    over algorithm classes when one of them is SAC, any other case when its code names ``SAC``."""
    from stable_baselines3.common.base_class import BaseAlgorithm

    function = getattr(item, "function", None)
    if function is None:
        return False
    params = list(getattr(getattr(item, "callspec", None), "params", {}).values())
    used = _referenced(function.__code__, item.module.__dict__)
    algorithms = [v for v in params if isinstance(v, type) and issubclass(v, BaseAlgorithm)]
    uses_sac = sac_class in algorithms if algorithms else "SAC" in used
    if mode != "equi":
        return uses_sac
    return uses_sac and ("CnnPolicy" in used or "CnnPolicy" in params)


def _twin_nodeid(nodeid: str) -> str:
    """The node id of the SAC twin: pytest names a class parameter after the class (``[False-SymVDSAC]``)."""
    name, bracket, ids = nodeid.partition("[")
    if not bracket:
        return nodeid
    student = _PEER["sac"].__name__
    return name + "[" + "-".join("SAC" if part == student else part for part in ids[:-1].split("-")) + "]"


def _square_fake_image_env(base: type) -> type:
    class SquareFakeImageEnv(base):  # type: ignore[misc, valid-type]
        """SB3's ``FakeImageEnv`` with a square screen of side ``2**floor(log2(min(height, width)))``."""

        def __init__(self, *args: Any, screen_height: int = 84, screen_width: int = 84, **kwargs: Any):
            side = 1 << (min(screen_height, screen_width).bit_length() - 1)
            super().__init__(*args, screen_height=side, screen_width=side, **kwargs)

    return SquareFakeImageEnv


def pytest_configure(config: Any) -> None:
    mode = os.environ.get("SB3_PEER_MODE")
    if mode is None:
        return
    if mode not in MODES:
        raise ValueError(f"SB3_PEER_MODE must be one of {MODES}, got {mode!r}")
    import stable_baselines3
    import torch

    torch.set_num_threads(1)
    if mode != "sac":
        # Imported first, so that sb3_symvd binds the real SAC before the name is rebound for the test modules.
        import stable_baselines3.common.envs as sb3_envs

        from sb3_symvd import EquiCnnPolicy, SymVDSAC

        student: type = SymVDSAC
        if mode == "equi":
            student = type(
                "EquiCnnSymVDSAC",
                (SymVDSAC,),
                {
                    "__doc__": "SymVDSAC whose 'CnnPolicy' is EquiCnnPolicy.",
                    "__module__": __name__,
                    "policy_aliases": {**SymVDSAC.policy_aliases, "CnnPolicy": EquiCnnPolicy},
                },
            )
            sb3_envs.FakeImageEnv = _square_fake_image_env(sb3_envs.FakeImageEnv)
        stable_baselines3.SAC = student
    _PEER.update(mode=mode, sac=stable_baselines3.SAC, results={})


def pytest_collection_modifyitems(config: Any, items: list[Any]) -> None:
    if not _PEER:
        return
    keep = [item for item in items if _uses(item, _PEER["sac"], _PEER["mode"])]
    dropped = [item for item in items if item not in keep]
    if dropped:
        config.hook.pytest_deselected(items=dropped)
    items[:] = keep


def _message(report: Any) -> str:
    if report.skipped and isinstance(report.longrepr, tuple):
        return str(report.longrepr[2])
    crash = getattr(report.longrepr, "reprcrash", None)
    text = crash.message if crash is not None else str(report.longrepr)
    return " ".join(text.split())[:400]


def pytest_runtest_logreport(report: Any) -> None:
    """One outcome per case: the first phase (setup, call, teardown) that did not pass decides."""
    if not _PEER:
        return
    fresh = {"outcome": PASSED, "message": "", "duration": 0.0}
    entry = _PEER["results"].setdefault(_twin_nodeid(report.nodeid), fresh)
    entry["duration"] += report.duration
    if entry["outcome"] == PASSED and not report.passed:
        entry["outcome"] = "skipped" if report.skipped else ("failed" if report.when == "call" else "error")
        entry["message"] = _message(report)


def pytest_sessionfinish(session: Any) -> None:
    if _PEER:
        Path(os.environ["SB3_PEER_RESULTS"]).write_text(json.dumps(_PEER["results"], indent=1, sort_keys=True))


# ================================================================================================ runner
def fetch_sb3_tests(cache: Path) -> tuple[str, Path]:
    """``(version, folder)``: SB3's ``tests/`` and ``pyproject.toml`` for the installed version, under ``cache``."""
    version = importlib.metadata.version("stable-baselines3")
    root = cache / version
    if (root / "tests").is_dir():
        return version, root
    with tempfile.TemporaryDirectory() as download:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                "--no-deps",
                "--no-binary",
                ":all:",
                "--quiet",
                "--dest",
                download,
                f"stable-baselines3=={version}",
            ],
            check=True,
        )
        (sdist,) = Path(download).glob("*.tar.gz")
        cache.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=cache))  # renamed into place once complete
        with tarfile.open(sdist) as archive:
            top = archive.getnames()[0].split("/")[0]
            wanted = [
                m
                for m in archive.getmembers()
                if m.name == f"{top}/pyproject.toml" or m.name.startswith(f"{top}/tests/")
            ]
            archive.extractall(staging, members=wanted, filter="data")
        (staging / top).rename(root)
        staging.rmdir()
    return version, root


@dataclasses.dataclass
class Run:
    mode: str
    files: list[str]
    results: dict[str, dict[str, Any]]


def run_mode(mode: str, files: list[str], sb3_root: Path, work: Path, timeout: int) -> Run:
    """One pytest process over ``files`` in ``mode``; returns its per-case outcomes (log in ``work/<mode>.log``)."""
    results_path = work / f"{mode}.json"
    results_path.unlink(missing_ok=True)
    env = dict(
        os.environ,
        SB3_PEER_MODE=mode,
        SB3_PEER_RESULTS=str(results_path),
        OMP_NUM_THREADS="1",
        PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parent), os.environ.get("PYTHONPATH", "")]),
    )
    command = [sys.executable, "-m", "pytest", "-p", Path(__file__).stem, "-p", "no:cacheprovider", "-q", "-rN"]
    command += [f"--timeout={timeout}", *[f"tests/{name}" for name in files]]
    with open(work / f"{mode}.log", "w") as log:
        print(f"[{mode}] {' '.join(command[1:])}  (log: {work / f'{mode}.log'})", flush=True)
        subprocess.run(command, cwd=sb3_root, env=env, stdout=log, stderr=subprocess.STDOUT, check=False)
    if not results_path.exists():
        raise RuntimeError(f"pytest wrote no results in mode {mode!r}; see {work / f'{mode}.log'}")
    return Run(mode, files, json.loads(results_path.read_text()))


def sac_results(files: list[str], sb3_root: Path, cache: Path, timeout: int, fresh: bool) -> dict[str, dict]:
    """SAC outcomes of ``files``, from the per-file cache where present (it depends only on the installed stack)."""
    import torch

    folder = cache / f"sac-torch{torch.__version__}"
    folder.mkdir(parents=True, exist_ok=True)
    missing = [name for name in files if fresh or not (folder / f"{name}.json").exists()]
    if missing:
        run = run_mode("sac", missing, sb3_root, folder, timeout)
        for name in missing:
            own = {k: v for k, v in run.results.items() if k.startswith(f"tests/{name}::")}
            (folder / f"{name}.json").write_text(json.dumps(own, indent=1, sort_keys=True))
    merged: dict[str, dict] = {}
    for name in files:
        merged.update(json.loads((folder / f"{name}.json").read_text()))
    return merged


def compare(sac: dict[str, dict], student: dict[str, dict], known: dict[str, str]) -> dict[str, list[str]]:
    """Node ids of the student's cases that do not pass: ``twin`` where SAC passes (unless ``known``), ``known``
    (a documented difference), ``both`` where SAC does not pass either."""
    found: dict[str, list[str]] = {"twin": [], "known": [], "both": []}
    for nodeid, result in sorted(student.items()):
        if result["outcome"] == PASSED:
            continue
        reference = sac.get(nodeid, {"outcome": "missing"})["outcome"]
        if reference == PASSED:
            found["known" if nodeid in known else "twin"].append(nodeid)
        elif not (result["outcome"] == reference == "skipped"):
            found["both"].append(nodeid)
    return found


def _message_of(results: dict[str, dict], nodeid: str) -> str:
    return results[nodeid]["message"] if nodeid in results else "no such case"


def report(sac: dict[str, dict], runs: list[Run]) -> tuple[str, dict[str, Any]]:
    """A text report (per-case table, counts, twin failures with their messages) and its JSON twin."""
    labels = {"symvd": "SymVDSAC", "equi": "EquiCnnPolicy"}
    nodeids = sorted({n for run in runs for n in run.results})
    width = max((len(n) for n in nodeids), default=10)
    header = f"{'case':<{width}}  {'SAC':<8}" + "".join(f"  {labels[r.mode]:<13}" for r in runs)
    lines = [header, "-" * len(header)]
    for nodeid in nodeids:
        row = f"{nodeid:<{width}}  {sac.get(nodeid, {}).get('outcome', '-'):<8}"
        row += "".join(f"  {r.results.get(nodeid, {}).get('outcome', '-'):<13}" for r in runs)
        lines.append(row)
    summary: dict[str, Any] = {}
    for run in runs:
        known = KNOWN_DIFFERENCES.get(run.mode, {})
        found = compare(sac, run.results, known)
        outcomes = [r["outcome"] for r in run.results.values()]
        counts = {o: outcomes.count(o) for o in sorted(set(outcomes))}
        summary[run.mode] = dict(
            cases=len(outcomes),
            counts=counts,
            twin_failures={n: run.results[n]["message"] for n in found["twin"]},
            known_differences={n: known[n] for n in found["known"]},
            both_fail={n: f"SAC: {_message_of(sac, n)} | {run.results[n]['message']}" for n in found["both"]},
        )
        lines += ["", f"{labels[run.mode]}: {len(outcomes)} cases {counts}; twin failures: {len(found['twin'])}"]
        lines += [f"  TWIN FAIL {n}: {run.results[n]['message']}" for n in found["twin"]]
        lines += [f"  known difference {n}: {known[n]}" for n in found["known"]]
        lines += [f"  both fail {n}: {summary[run.mode]['both_fail'][n]}" for n in found["both"]]
    return "\n".join(lines), summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--files", nargs="+", default=list(SAC_TEST_FILES), help="SB3 test files (tests/<name>)")
    parser.add_argument("--modes", nargs="+", default=["symvd", "equi"], choices=MODES[1:])
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="download / SAC-outcome cache")
    parser.add_argument("--timeout", type=int, default=900, help="seconds per case (pytest-timeout)")
    parser.add_argument("--fresh-sac", action="store_true", help="rerun the SAC cases instead of using the cache")
    parser.add_argument("--json", type=Path, help="write the summary (counts, failures, messages) as JSON here")
    parser.add_argument("--failures-file", type=Path, help="write the text report here as well")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.files) - set(SAC_TEST_FILES))
    if unknown:
        parser.error(f"unknown SB3 test files {unknown}; expected some of {list(SAC_TEST_FILES)}")

    version, sb3_root = fetch_sb3_tests(args.cache)
    print(f"stable-baselines3 {version} tests in {sb3_root}", flush=True)
    sac = sac_results(args.files, sb3_root, args.cache / version, args.timeout, args.fresh_sac)
    work = Path(tempfile.mkdtemp(prefix="sb3-peer-"))
    runs = []
    for mode in args.modes:
        files = [f for f in args.files if mode != "equi" or f in CNN_TEST_FILES]
        if files:
            runs.append(run_mode(mode, files, sb3_root, work, args.timeout))
    text, summary = report(sac, runs)
    command = " ".join(["python", "scripts/run_sb3_tests.py", *(argv if argv is not None else sys.argv[1:])])
    text = f"stable-baselines3 {version}; command: {command}\n\n{text}"
    print(text)
    if args.failures_file:
        args.failures_file.write_text(text + "\n")
    if args.json:
        args.json.write_text(json.dumps(dict(version=version, command=command, **summary), indent=1))
    return int(any(run["twin_failures"] for run in summary.values()))


if __name__ == "__main__":
    sys.exit(main())
