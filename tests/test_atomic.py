"""Atomic saves: a write that fails part-way leaves the previous file intact (models, replay buffers, sidecars)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from sb3_symvd.common.atomic import atomic_path, atomic_write, sb3_save_path

TESTS = Path(__file__).parent


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_atomic_write_replaces_on_success_and_keeps_the_old_file_on_an_error(tmp_path):
    target = tmp_path / "sub" / "file.txt"
    with atomic_write(target) as file:  # the folder is created, like SB3's save does
        file.write("old")
    with pytest.raises(RuntimeError), atomic_write(target) as file:
        file.write("new, half written")
        raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert leftovers(target.parent) == []
    with atomic_write(target, "wb") as file:
        file.write(b"new")
    assert target.read_bytes() == b"new"


def test_atomic_path_leaves_nothing_when_the_caller_wrote_nothing(tmp_path):
    with pytest.raises(FileNotFoundError), atomic_path(tmp_path / "never.bin"):
        pass
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_refuses_read_modes(tmp_path):
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb', got 'a'"), atomic_write(tmp_path / "x", "a"):
        pass


def test_sb3_save_path_adds_the_suffix_only_when_missing():
    assert sb3_save_path("run/model", "zip") == Path("run/model.zip")
    assert sb3_save_path("run/model.zip", "zip") == Path("run/model.zip")
    assert sb3_save_path("run/buffer.pkl", "pkl") == Path("run/buffer.pkl")


# A real failing write: the second save of each file under a file-size limit (EFBIG, as with a full disk, ENOSPC).
FAILING_SAVE = textwrap.dedent(
    """
    import resource, signal, sys
    from pathlib import Path
    from stable_baselines3.common.env_util import make_vec_env
    from toy_env import BiasedTeacher, ToyReachGraspEnv
    from sb3_symvd import SymVDSAC

    folder = Path(sys.argv[1])
    env = make_vec_env(ToyReachGraspEnv, n_envs=1, seed=0)
    model = SymVDSAC("MlpPolicy", env, teacher=BiasedTeacher(), n_demo_episodes=2, batch_size=8, buffer_size=500,
                     policy_kwargs=dict(net_arch=[16]), seed=0, distill="naive")
    model.learn(10)
    model.save(folder / "model")               # model.zip, as SB3 names it
    model.save_replay_buffer(folder / "buffer")  # buffer.pkl
    sizes = {name: (folder / name).stat().st_size for name in ("model.zip", "buffer.pkl")}
    print(sizes)
    model.learn(20, reset_num_timesteps=False)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of the signal that would kill the process
    limit = min(sizes.values()) // 2  # both files are cut short half-way
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    for save in (lambda: model.save(folder / "model"), lambda: model.save_replay_buffer(folder / "buffer.pkl")):
        try:
            save()
        except OSError as error:
            print("failed:", error.errno)
        else:
            sys.exit("the save under the size limit did not fail")
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="RLIMIT_FSIZE is POSIX")
def test_a_save_that_fails_part_way_keeps_the_previous_model_and_buffer_loadable(tmp_path):
    from stable_baselines3.common.save_util import load_from_pkl

    from sb3_symvd import SymVDSAC

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-c", FAILING_SAVE, str(tmp_path)], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count("failed: 27") == 2, done.stdout  # EFBIG for the model and for the buffer
    loaded = SymVDSAC.load(tmp_path / "model.zip", teacher=None)
    assert loaded.num_timesteps == 10  # the first save, intact
    assert load_from_pkl(tmp_path / "buffer.pkl").size() > 0
    assert leftovers(tmp_path) == []
