"""TinyVLA: its tokenizers, save/load, the runner's refusal of orbit modes, and the whole VLA path end to end
(export -> train-vla -> serve in its own process -> SymVDSAC distils over HTTP -> evaluate)."""

import contextlib
import dataclasses
import io
import json
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_symvd import SymVDSAC
from sb3_symvd.experiments.configs import get_preset
from sb3_symvd.experiments.plan import plan_runs
from sb3_symvd.teachers import VLAClient, VLATeacher, make_seeded_vec_env
from sb3_symvd.teachers.__main__ import main as teachers_main
from sb3_symvd.teachers.tiny_vla import ActionTokenizer, InstructionTokenizer, TinyVLA, package_instructions
from sb3_symvd.teachers.vla import BadRequest

STATS = {"symvd": {"min": [-0.05, -0.05, -0.05, 0.0, 0.0, -0.5, 0.0], "max": [0.05, 0.05, 0.05, 0.0, 0.0, 0.5, 1.0]}}
SMALL = {"image_size": 32, "channels": [4, 8, 8, 8], "text_dim": 8, "hidden": 16}
ENV_KWARGS = {"obs_size": 32, "max_episode_steps": 8}


def test_instruction_tokenizer_covers_the_package_and_pads():
    tokenizer = InstructionTokenizer(InstructionTokenizer.vocabulary_of(package_instructions()), max_length=6)
    ids = tokenizer.encode(["Pull the handle to open the drawer.", "Fly to the moon", ""])
    assert ids.shape == (3, 6) and ids.dtype == th.int64
    assert (ids[0] > 1).all()  # every word known, cut to 6 tokens
    known = tokenizer.vocabulary.index
    assert ids[1].tolist() == [1, known("to"), known("the"), 1, 0, 0]  # unknown words are 1, padding 0
    assert ids[2].tolist() == [1, 0, 0, 0, 0, 0]  # no word: one unknown token, never an all-padding row


def test_action_tokens_round_trip_within_half_a_bin():
    tokenizer = ActionTokenizer(STATS["symvd"]["min"], STATS["symvd"]["max"])
    actions = np.random.default_rng(0).uniform(tokenizer.low, tokenizer.high, (50, 7)).astype(np.float32)
    bins = tokenizer.encode(actions)
    assert bins.min() >= 0 and bins.max() <= 255
    half_bin = (tokenizer.high - tokenizer.low) / 256 / 2
    assert (np.abs(tokenizer.decode(bins) - actions) <= half_bin + 1e-7).all()
    assert (tokenizer.encode(np.full((1, 7), 9.0)) == 255).all() and (tokenizer.encode(np.full(7, -9.0)) == 0).all()
    assert (tokenizer.decode(bins)[:, 3:5] == 0).all()  # roll and pitch: constant in the data, decoded as it
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        ActionTokenizer([0.0] * 5, [1.0] * 5)


def test_save_load_predicts_the_same_and_bad_inputs(tmp_path):
    model = TinyVLA.for_dataset(STATS, **SMALL)
    image = np.random.default_rng(1).integers(0, 255, (224, 224, 3), dtype=np.uint8)
    action = model.predict(image, "Pick up the object.")
    assert action.shape == (1, 7) and action.dtype == np.float32
    loaded = TinyVLA.load(model.save(tmp_path / "m.pt"))
    np.testing.assert_array_equal(loaded.predict(image, "Pick up the object.", unnorm_key="symvd"), action)
    with pytest.raises(BadRequest, match=r"unnorm_key must be one of \['symvd'\], got 'bridge'"):
        model.predict(image, "Pick up the object.", unnorm_key="bridge")
    with pytest.raises(ValueError, match=r"image_size must be a multiple of 16 \(4 stride-2 convolutions\), got 40"):
        TinyVLA.for_dataset(STATS, image_size=40)
    with pytest.raises(FileNotFoundError, match="no TinyVLA checkpoint"):
        TinyVLA.load(tmp_path / "missing.pt")


# ------------------------------------------------------------------------------------------------ the runner
def test_the_reference_vla_preset_is_the_reference_budget_with_the_vla_teachers():
    reference, vla = get_preset("reference"), get_preset("reference_vla")
    assert vla.teachers == get_preset("cpu_vla").teachers
    assert dataclasses.replace(vla, teachers=reference.teachers) == reference


@pytest.mark.parametrize("preset_name", ["cpu_vla", "reference_vla"])
def test_runner_refuses_orbit_modes_with_a_vla_teacher(tmp_path, preset_name):
    preset = get_preset(preset_name)
    specs = plan_runs("vla_baseline", ["block_pulling"], [0], preset, tmp_path)
    assert sorted(s.config for s in specs) == ["naive", "naive_equi", "sac", "symvd"]
    assert specs[0].preset.teacher_for("block_pulling")["kind"] == "vla_http"
    with pytest.raises(ValueError, match=r"\['orbit', 'orbit_planar'\] do not apply.*front-view image"):
        plan_runs("orbit", ["block_pulling"], [0], preset, tmp_path)
    wrapped = preset.with_overrides(
        {"teachers.drawer_opening": {"kind": "world_bias", "teacher": {"kind": "vla_local", "model_path": "x"}}}
    )
    with pytest.raises(ValueError, match=r"\['orbit'\] do not apply to drawer_opening's vla_local"):
        plan_runs("vla_baseline", ["drawer_opening"], [0], wrapped, tmp_path, configs=["orbit", "symvd"])
    observing = preset.with_overrides(
        {"teachers.block_pulling": {"kind": "vla_http", "url": "x", "send_observation": True}}
    )
    assert len(plan_runs("orbit", ["block_pulling"], [0], observing, tmp_path)) == 4  # it sees the student's view


# ---------------------------------------------------------------------------------------------- end to end
def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Export -> train-vla, through the teachers CLI: (checkpoint path, sidecar record, training root)."""
    root = tmp_path_factory.mktemp("vla")
    env_args = ["--env", "symvd/BlockReaching-v0", "--env-kwargs", json.dumps(ENV_KWARGS)]
    assert teachers_main(["export", *env_args, "--episodes", "2", "--output", str(root / "demos")]) == 0
    train = ["train-vla", "--datasets", str(root / "demos"), "--out", str(root / "vla"), "--eval-every", "2"]
    train += ["--env-kwargs", json.dumps(ENV_KWARGS), "--model-kwargs", json.dumps(SMALL), "--batch-size", "8"]
    train += ["--screen-episodes", "1", "--final-episodes", "1", "--threshold", "2.0"]  # 2.0: never reached
    assert teachers_main([*train, "--max-updates", "2"]) == 1  # exit 1: the threshold was not reached
    with contextlib.redirect_stdout(io.StringIO()) as output:
        assert teachers_main([*train, "--max-updates", "4"]) == 1
    sidecar = json.loads((root / "vla" / "block_reaching" / "tiny_vla.teacher.json").read_text())
    return root / "vla" / "block_reaching" / "tiny_vla.pt", sidecar, root, output.getvalue()


def test_train_vla_resumes_and_writes_the_sidecar(trained):
    path, sidecar, root, output = trained
    assert "at 2 updates" in output.split("resuming")[1]  # the second call went on from the first one's state
    assert sidecar["updates"] == 4 and [e["updates"] for e in sidecar["evaluations"]] == [2, 4]
    assert sidecar["reached_threshold"] is False and sidecar["n_final_episodes"] == 1
    assert sidecar["datasets"][0]["tasks"] == ["Move the gripper to the block."]
    assert sidecar["settings"]["max_updates"] == 4 and sidecar["model_path"] == str(path)
    with pytest.raises(ValueError, match="other training settings"):
        teachers_main(["train-vla", "--datasets", str(root / "demos"), "--out", str(root / "vla"), "--seed", "1"])


@pytest.fixture(scope="module")
def served(trained):
    """``python -m sb3_symvd.teachers serve --tiny-vla`` in its own process: the base URL."""
    port = _free_port()
    command = [sys.executable, "-m", "sb3_symvd.teachers", "serve", "--tiny-vla", str(trained[0]), "--port", str(port)]
    server = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    try:
        assert "serving TinyVLA" in server.stdout.readline()
        yield f"http://127.0.0.1:{port}"
    finally:
        server.terminate()
        server.wait(10)


def test_http_and_in_process_give_the_same_labels(trained, served):
    """Two envs, as the reference budget's vector env queries the teacher once per env and step."""
    env = make_seeded_vec_env("symvd/BlockReaching-v0", n_envs=2, seed=5, env_kwargs=ENV_KWARGS)
    local, remote = VLATeacher(TinyVLA.load(trained[0])), VLATeacher(VLAClient(served))
    obs = env.reset()
    for _ in range(4):
        labels = local.act(env, obs)
        np.testing.assert_array_equal(remote.act(env, obs), labels)
        obs, *_ = env.step(labels)
    assert remote.n_queries == local.n_queries == 8


def test_symvd_distils_the_served_tiny_vla_and_evaluates(served):
    env = make_seeded_vec_env("symvd/BlockReaching-v0", n_envs=1, seed=7, env_kwargs=ENV_KWARGS)
    teacher = VLATeacher(VLAClient(served, timeout=5.0))
    model = SymVDSAC(
        "EquiCnnPolicy",
        env,
        teacher=teacher,
        distill="symmetric",
        policy_kwargs={"n_hidden": 4},
        n_demo_episodes=1,
        batch_size=8,
        buffer_size=200,
        learning_starts=0,
        seed=0,
    ).learn(20)
    assert model.num_timesteps == 20 and teacher.n_queries >= 20  # the demonstrations and every step's label
    mean_reward, _ = evaluate_policy(model, env, n_eval_episodes=1)
    assert np.isfinite(mean_reward)
