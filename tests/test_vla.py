"""The VLA teacher: the action mapping, the /act client against real localhost servers, chunks, error paths."""

import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import gymnasium as gym
import json_numpy
import numpy as np
import pytest
from toy_env import ToyReachGraspEnv

from sb3_symvd.symmetry import DTHETA, DX, DY, DZ, GRIPPER
from sb3_symvd.teachers import (
    ActServer,
    OpenVLAInProcess,
    PlannerTeacher,
    VLAActionMapping,
    VLAClient,
    VLATeacher,
    evaluate_teacher,
    make_seeded_vec_env,
    make_teacher,
)
from sb3_symvd.teachers.vla import (
    VLARequestRejected,
    VLAServerError,
    env_planner_handler,
    observation_policy_handler,
)

IMAGE = np.zeros((8, 8, 3), dtype=np.uint8)


class FrontView(gym.Wrapper):
    """The toy env with the two things a VLA teacher reads: ``render_front_view()`` and ``instruction``."""

    instruction = "Grasp the block."

    def render_front_view(self) -> np.ndarray:
        blob = self.env.unwrapped._obs()[0]
        return np.repeat((255 * blob)[..., None], 3, axis=2).astype(np.uint8)


def front_view_env(**kwargs):
    return FrontView(ToyReachGraspEnv(**kwargs))


# ------------------------------------------------------------------------------------------------------ mapping
def test_mapping_scales_frames_and_gripper():
    mapping = VLAActionMapping()
    vla = np.array([0.05, -0.025, 0.01, 0.3, -0.2, math.pi / 16, 1.0])
    env_action = mapping.to_env(vla)
    np.testing.assert_allclose(env_action[[DX, DY, DZ]], [1.0, -0.5, 0.2], atol=1e-6)
    assert env_action[DTHETA] == pytest.approx(0.25)  # pi/16 of the envs' pi/4 yaw step
    assert env_action[GRIPPER] == pytest.approx(1.0)  # 1 = open
    assert mapping.to_env(np.array([0, 0, 0, 0, 0, 0, 0.0]))[GRIPPER] == pytest.approx(-1.0)  # closed
    np.testing.assert_allclose(mapping.to_env(np.array([1.0, 0, 0, 0, 0, 0, 1]))[DX], 1.0)  # clipped
    turned = VLAActionMapping(frame_yaw=math.pi / 2).to_env(np.array([0.05, 0, 0, 0, 0, 0, 1]))
    np.testing.assert_allclose(turned[[DX, DY]], [0.0, 1.0], atol=1e-6)  # VLA +x is world +y
    inverted = VLAActionMapping(gripper_open=-1.0, gripper_closed=1.0, binarize_gripper=True)
    assert inverted.to_env(np.array([0, 0, 0, 0, 0, 0, -0.8]))[GRIPPER] == 1.0
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (20, 5)).astype(np.float32)
    for m in (mapping, VLAActionMapping(frame_yaw=0.7, translation_scale=0.03, rotation_scale=math.pi / 8)):
        np.testing.assert_allclose(m.to_env(m.to_vla(actions)), actions, atol=1e-5)
    with pytest.raises(ValueError, match="7 components"):
        mapping.to_env(np.zeros(5))
    with pytest.raises(ValueError, match="must differ"):
        VLAActionMapping(gripper_open=0.0, gripper_closed=0.0)


# ----------------------------------------------------------------------------------------- client and server
def test_vla_teacher_over_http_reproduces_the_planner():
    vec_env = make_seeded_vec_env(front_view_env, n_envs=1, seed=0)
    with ActServer(env_planner_handler(vec_env.envs[0])) as server:
        teacher = make_teacher({"kind": "vla_http", "url": server.url, "timeout": 5.0})
        obs = vec_env.reset()
        for _ in range(5):
            np.testing.assert_allclose(teacher.act(vec_env, obs), PlannerTeacher().act(vec_env, obs), atol=1e-6)
            obs, *_ = vec_env.step(PlannerTeacher().act(vec_env, obs))
        result = evaluate_teacher(teacher, vec_env, n_episodes=5)
        assert result.mean_reward == 1.0
        assert server.n_requests == 5 + sum(result.episode_lengths)


def test_chunks_are_consumed_step_by_step_and_dropped_on_reset():
    calls = []

    def handler(payload):
        calls.append(payload["instruction"])
        base = len(calls) * 10
        chunk = np.zeros((6, 7))
        chunk[:, 0] = 0.001 * (base + np.arange(6))  # x encodes (call, row)
        return chunk

    vec_env = make_seeded_vec_env(front_view_env, n_envs=2, seed=0)
    obs = vec_env.reset()
    with ActServer(handler) as server:
        teacher = VLATeacher(VLAClient(server.url), chunk_size=4)
        rows = [teacher.act(vec_env, obs)[:, DX] * 0.05 / 0.001 for _ in range(5)]
        assert len(calls) == 4 and calls[0] == FrontView.instruction  # 2 envs x (1 query at step 0 + 1 at step 4)
        np.testing.assert_allclose([r[0] for r in rows], [10, 11, 12, 13, 30], atol=1e-3)
        np.testing.assert_allclose([r[1] for r in rows], [20, 21, 22, 23, 40], atol=1e-3)
        teacher.reset(np.array([1]))
        rows = teacher.act(vec_env, obs)[:, DX] * 0.05 / 0.001
        np.testing.assert_allclose(rows, [31, 50], atol=1e-3)
        assert len(calls) == 5 and teacher.n_queries == 5


def test_observation_policies_can_be_served_too():
    vec_env = make_seeded_vec_env(front_view_env, n_envs=1, seed=1)
    obs = vec_env.reset()
    fixed = np.array([[0.5, -0.25, 0.5, -1.0, 0.25]], dtype=np.float32)
    with ActServer(observation_policy_handler(lambda o: np.repeat(fixed, len(o), 0))) as server:
        teacher = VLATeacher(VLAClient(server.url), send_observation=True)
        np.testing.assert_allclose(teacher.act(vec_env, obs), fixed, atol=1e-6)
        with pytest.raises(VLAServerError, match="send 'observation'"):
            VLATeacher(VLAClient(server.url, retries=0)).act(vec_env, obs)


# ------------------------------------------------------------------------------------------------- error paths
def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_server_down_is_a_clear_error_after_retries():
    client = VLAClient(f"http://127.0.0.1:{_free_port()}", timeout=0.5, retries=2, backoff=0.01)
    start = time.perf_counter()
    with pytest.raises(VLAServerError, match=r"failed after 3 attempt\(s\).*Is the server running"):
        client.predict(IMAGE, "grasp")
    assert time.perf_counter() - start < 5


def test_malformed_answers_and_bad_requests():
    answers = iter([np.zeros(3), np.zeros((2, 7, 1)), np.full(7, np.nan)])
    with ActServer(lambda payload: next(answers)) as server:
        client = VLAClient(server.url, retries=0)
        with pytest.raises(VLAServerError, match=r"shape \(3,\); expected \(7,\)"):
            client.predict(IMAGE, "grasp")
        with pytest.raises(VLAServerError, match=r"shape \(2, 7, 1\)"):
            client.predict(IMAGE, "grasp")
        with pytest.raises(VLAServerError, match="non-finite"):
            client.predict(IMAGE, "grasp")
        with pytest.raises(ValueError, match=r"image must be uint8 \(H, W, 3\)"):
            client.predict(IMAGE.astype(np.float32), "grasp")
        import requests

        answer = requests.post(server.url + "/act", data=json.dumps({"image": [1]}), timeout=5)
        assert answer.status_code == 400 and "instruction" in answer.json()["error"]


def test_server_errors_are_retried_and_rejections_are_not():
    attempts = []

    def flaky(payload):
        attempts.append(1)
        if len(attempts) < 3:
            raise RuntimeError("model not ready")
        return np.ones(7)

    with ActServer(flaky) as server:
        action = VLAClient(server.url, retries=2, backoff=0.01).predict(IMAGE, "grasp")
        np.testing.assert_allclose(action, np.ones((1, 7)))
        assert len(attempts) == 3
        attempts.clear()
        with pytest.raises(VLAServerError, match="RuntimeError: model not ready"):
            VLAClient(server.url, retries=1, backoff=0.01).predict(IMAGE, "grasp")
    with ActServer(lambda payload: np.ones(7)) as server:
        client = VLAClient(server.url.replace("/act", "") + "/wrong", retries=3)
        with pytest.raises(VLARequestRejected, match="HTTP 404"):
            client.predict(IMAGE, "grasp")


class _RawHandler(BaseHTTPRequestHandler):
    """Answers what the test puts in ``server.body``, after ``server.delay`` seconds (OpenVLA's variants)."""

    def log_message(self, *args):
        pass

    def do_POST(self):
        self.rfile.read(int(self.headers["Content-Length"]))
        time.sleep(self.server.delay)
        body = self.server.body.encode()
        try:
            self.send_response(200)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)
        except BrokenPipeError:  # the client timed out first
            pass


@pytest.fixture
def raw_server():
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _RawHandler)
    httpd.delay, httpd.body = 0.0, ""
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield httpd
    httpd.shutdown()
    httpd.server_close()


def test_openvla_answer_encodings_non_json_and_timeouts(raw_server):
    url = f"http://127.0.0.1:{raw_server.server_address[1]}"
    action = np.arange(7, dtype=np.float32) / 10
    client = VLAClient(url, timeout=1.0, retries=0)
    raw_server.body = json.dumps(json_numpy.dumps(action))  # deploy.py double_encode=True
    np.testing.assert_allclose(client.predict(IMAGE, "grasp")[0], action, atol=1e-7)
    raw_server.body = json.dumps(action.tolist())  # a plain JSON list
    np.testing.assert_allclose(client.predict(IMAGE, "grasp")[0], action, atol=1e-7)
    raw_server.body = "error"  # deploy.py's answer when the model failed
    with pytest.raises(VLAServerError, match="non-JSON: 'error'"):
        client.predict(IMAGE, "grasp")
    raw_server.body, raw_server.delay = json.dumps(action.tolist()), 0.6
    with pytest.raises(VLAServerError, match=r"timeout 0.2s"):
        VLAClient(url, timeout=0.2, retries=1, backoff=0.01).predict(IMAGE, "grasp")


# ------------------------------------------------------------------------------------------ in-process loader
def test_in_process_loader_prompt_and_missing_weights(tmp_path):
    assert OpenVLAInProcess.prompt("Pull the handle to open the drawer.") == (
        "In: What action should the robot take to pull the handle to open the drawer?\nOut:"
    )
    with pytest.raises(FileNotFoundError, match="no OpenVLA checkpoint"):
        OpenVLAInProcess(str(tmp_path / "openvla-7b"), device="cpu")
    with pytest.raises(FileNotFoundError, match="no OpenVLA checkpoint"):
        make_teacher({"kind": "vla_local", "model_path": str(tmp_path / "missing"), "device": "cpu"})


def test_openvla_model_class_resolves_a_trust_remote_code_checkpoint(tmp_path):
    """A local checkpoint whose config.json maps AutoModelForVision2Seq to its own module, as OpenVLA's does."""
    pytest.importorskip("transformers")
    from sb3_symvd.teachers.vla import openvla_model_class

    (tmp_path / "configuration_tiny.py").write_text(
        "from transformers import PretrainedConfig\n\n\n"
        "class TinyVLAConfig(PretrainedConfig):\n    model_type = 'tiny_vla'\n"
    )
    (tmp_path / "modeling_tiny.py").write_text(
        "from transformers import PreTrainedModel\n\nfrom .configuration_tiny import TinyVLAConfig\n\n\n"
        "class TinyVLAForActionPrediction(PreTrainedModel):\n    config_class = TinyVLAConfig\n\n"
        "    def predict_action(self, unnorm_key=None, do_sample=False, **inputs):\n        return [0.0] * 7\n"
    )
    auto_map = {
        "AutoConfig": "configuration_tiny.TinyVLAConfig",
        "AutoModelForVision2Seq": "modeling_tiny.TinyVLAForActionPrediction",
    }
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "tiny_vla", "auto_map": auto_map}))
    model_class = openvla_model_class(str(tmp_path))
    assert model_class.__name__ in ("TinyVLAForActionPrediction", "AutoModelForVision2Seq")
    if model_class.__name__ == "TinyVLAForActionPrediction":
        assert hasattr(model_class, "predict_action")


# ------------------------------------------------------------------------------ the package's own `serve --policy`
@pytest.fixture
def served_policy(tmp_path):
    """``python -m sb3_symvd.teachers serve --policy`` of a small saved SAC, in its own process: (url, model)."""
    import subprocess
    import sys

    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", ToyReachGraspEnv(size=16), buffer_size=10_000, seed=0, policy_kwargs={"net_arch": [8]})
    model.save(tmp_path / "policy.zip")
    port = _free_port()
    command = [sys.executable, "-m", "sb3_symvd.teachers", "serve", "--policy", str(tmp_path / "policy.zip")]
    server = subprocess.Popen([*command, "--port", str(port)], stdout=subprocess.PIPE, text=True)
    try:
        assert "serving policy" in server.stdout.readline()
        yield f"http://127.0.0.1:{port}", model
    finally:
        server.terminate()
        server.wait(10)


def test_served_policy_rejects_requests_without_observation_with_400_and_no_retry(served_policy):
    url, model = served_policy
    vec_env = make_seeded_vec_env(front_view_env, n_envs=1, seed=3, env_kwargs={"size": 16})
    obs = vec_env.reset()
    start = time.perf_counter()
    with pytest.raises(VLARequestRejected, match=r"HTTP 400.*send 'observation'.*send_observation"):
        VLATeacher(VLAClient(url, retries=2, backoff=2.0)).act(vec_env, obs)
    assert time.perf_counter() - start < 1.5, "a 4xx answer was retried"

    import requests

    bad_shape = json_numpy.dumps({"image": IMAGE, "instruction": "grasp", "observation": np.zeros(3)})
    answer = requests.post(url + "/act", data=bad_shape, timeout=5)
    assert answer.status_code == 400 and "shape (2, 16, 16)" in answer.json()["error"]
    not_numeric = json.dumps({"image": IMAGE.tolist(), "instruction": "grasp", "observation": "pixels"})
    answer = requests.post(url + "/act", data=not_numeric, timeout=5)
    assert answer.status_code == 400 and "numeric array" in answer.json()["error"]

    teacher = VLATeacher(VLAClient(url), send_observation=True)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(teacher.act(vec_env, obs), expected, atol=1e-5)


def test_policy_teachers_load_without_a_replay_buffer(tmp_path):
    from stable_baselines3 import SAC

    from sb3_symvd.teachers import PolicyTeacher

    SAC("MlpPolicy", ToyReachGraspEnv(size=16), buffer_size=50_000, policy_kwargs={"net_arch": [8]}).save(
        tmp_path / "policy.zip"
    )
    model = PolicyTeacher(tmp_path / "policy.zip").model
    assert model.replay_buffer.buffer_size == 1 and model.buffer_size == 1


def test_docs_spec_table_lists_every_key_of_every_teacher_kind():
    import inspect
    import re
    from pathlib import Path

    from sb3_symvd.teachers.registry import TEACHER_KINDS

    page = (Path(__file__).resolve().parents[1] / "docs" / "guide" / "teachers.md").read_text()
    rows = {m.group(1): m.group(0) for m in re.finditer(r'^\| `\{"kind": "(\w+)"[^`]*\}`', page, re.MULTILINE)}
    assert sorted(rows) == sorted(k for k in TEACHER_KINDS if k != "planner")
    for kind, row in rows.items():
        listed = set(re.findall(r'"(\w+)":', row)) - {"kind"}
        parameters = set(inspect.signature(TEACHER_KINDS[kind]).parameters) - {"base"}  # base: Python objects only
        assert listed == parameters, f"docs row {kind!r}: missing {parameters - listed}, extra {listed - parameters}"


def test_serve_help_lists_defaults_without_rst(capsys):
    from sb3_symvd.teachers.__main__ import main as teachers_main

    with pytest.raises(SystemExit):
        teachers_main(["serve", "--help"])
    text = capsys.readouterr().out
    assert "(default: 8000)" in text and "(default: 127.0.0.1)" in text and "``" not in text
