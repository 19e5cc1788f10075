"""A VLA as a teacher: the OpenVLA REST protocol (client and server), action chunks, and an in-process loader.

Protocol (the one of OpenVLA's ``vla-scripts/deploy.py``): ``POST {url}/act`` with a JSON body
``{"image": <uint8 H x W x 3 array, json-numpy encoded>, "instruction": str, "unnorm_key": str (optional)}``;
the answer is the action, a json-numpy array (or a plain JSON list) of shape ``(7,)`` — ``[x, y, z, roll, pitch,
yaw, gripper]`` — or, for chunking models such as OpenVLA-OFT, ``(chunk, 7)``. Like ``deploy.py`` the server also
accepts a body ``{"encoded": "<json string of the body>"}`` and the client also accepts an answer that is a JSON
string holding the json-numpy encoding. Extension (ignored by OpenVLA's server): ``"observation"``, the student's
observation, sent when ``VLATeacher(send_observation=True)`` so any observation-based policy can be served.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_symvd.extras import OptionalModule, require
from sb3_symvd.teachers.base import Teacher
from sb3_symvd.teachers.vla_mapping import VLA_ACTION_DIM, VLAActionMapping

json_numpy = OptionalModule("json_numpy", extra="vla", feature="the VLA HTTP protocol")
requests = OptionalModule("requests", extra="vla", feature="the VLA HTTP client")

#: The OpenVLA prompt; ``{instruction}`` is the task instruction (the paper's table of instructions).
OPENVLA_PROMPT = "In: What action should the robot take to {instruction}?\nOut:"


class VLAServerError(RuntimeError):
    """The VLA server could not be reached or gave an unusable answer."""


class VLARequestRejected(VLAServerError):
    """The server answered the request with an HTTP 4xx error (retrying will not help)."""


class BadRequest(ValueError):
    """A request lacks or malforms a field its handler needs: the server answers HTTP 400 with this message."""


def _decode_action(payload: Any) -> np.ndarray:
    """A server's answer (json-numpy dict, list, double-encoded string, or ``{"action": ...}``) -> float array."""
    if isinstance(payload, str):
        payload = json_numpy.loads(payload)
    if isinstance(payload, dict) and "action" in payload:
        payload = payload["action"]
    if isinstance(payload, dict) and "__numpy__" in payload:
        payload = json_numpy.object_hook(payload)
    try:
        return np.asarray(payload, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise VLAServerError(f"answer is not a numeric array: {str(payload)[:200]!r}") from error


class VLAClient:
    """Client of the ``POST /act`` protocol with a timeout and retries.

    :param url: server base URL, e.g. ``http://127.0.0.1:8000`` (``/act`` is appended).
    :param timeout: seconds per request (connect and read).
    :param retries: extra attempts after a failed request (connection errors, timeouts, HTTP 5xx).
    :param backoff: seconds to wait before the first retry, doubled after each.
    """

    def __init__(self, url: str, timeout: float = 10.0, retries: int = 2, backoff: float = 0.2):
        self.url = url.rstrip("/") + "/act"
        self.timeout, self.retries, self.backoff = timeout, retries, backoff
        self._session = requests.Session()

    def predict(
        self,
        image: np.ndarray,
        instruction: str,
        unnorm_key: str | None = None,
        observation: np.ndarray | None = None,
    ) -> np.ndarray:
        """The action (chunk) for one front-view ``image`` (uint8 ``(H, W, 3)``): float64 ``(chunk, 7)``."""
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
            raise ValueError(f"image must be uint8 (H, W, 3), got {image.dtype} {image.shape}")
        body: dict[str, Any] = {"image": image, "instruction": instruction}
        if unnorm_key is not None:
            body["unnorm_key"] = unnorm_key
        if observation is not None:
            body["observation"] = np.asarray(observation)
        data = json_numpy.dumps(body)
        response = self._post(data)
        try:
            answer = json.loads(response.text)
        except json.JSONDecodeError as error:
            raise VLAServerError(f"{self.url} answered with non-JSON: {response.text[:200]!r}") from error
        return self._validate(_decode_action(answer))

    def _post(self, data: str):
        """POST with retries on connection errors, timeouts and HTTP 5xx; HTTP 4xx fails at once."""
        delay, last_error = self.backoff, None
        for attempt in range(self.retries + 1):
            try:
                response = self._session.post(
                    self.url, data=data, headers={"Content-Type": "application/json"}, timeout=self.timeout
                )
            except (requests.ConnectionError, requests.Timeout) as error:
                last_error = error
            else:
                if response.status_code == 200:
                    return response
                if response.status_code < 500:
                    raise VLARequestRejected(
                        f"{self.url} refused the request: HTTP {response.status_code}: {response.text[:200]}"
                    )
                last_error = VLAServerError(f"HTTP {response.status_code}: {response.text[:200]}")
            if attempt < self.retries:
                time.sleep(delay)
                delay *= 2
        raise VLAServerError(
            f"VLA server at {self.url} failed after {self.retries + 1} attempt(s) (timeout {self.timeout}s): "
            f"{last_error}. Is the server running (`python -m sb3_symvd.teachers serve ...` or OpenVLA's deploy.py)?"
        )

    def _validate(self, answer: np.ndarray) -> np.ndarray:
        action = answer[None] if answer.ndim == 1 else answer
        if action.ndim != 2 or action.shape[1] != VLA_ACTION_DIM or action.shape[0] < 1:
            raise VLAServerError(
                f"{self.url} answered an action of shape {answer.shape}; expected ({VLA_ACTION_DIM},) or "
                f"(chunk, {VLA_ACTION_DIM}) = [x, y, z, roll, pitch, yaw, gripper]"
            )
        if not np.all(np.isfinite(action)):
            raise VLAServerError(f"{self.url} answered non-finite actions: {action.tolist()}")
        return action


class VLATeacher(Teacher):
    """A VLA (any ``predict(image, instruction, unnorm_key)`` backend) as a teacher, consuming action chunks.

    Per sub-env, the first ``chunk_size`` actions of each answer are queued and executed one per step; a new query
    is made when the queue is empty, and ``reset`` drops the queues of ended episodes. Images come from
    ``env.env_method("render_front_view")``, instructions from ``env.get_attr("instruction")`` unless given.

    :param backend: a ``VLAClient``, an ``OpenVLAInProcess``, or any object with that ``predict`` method.
    :param mapping: the 7-d -> 5-d action map (``vla_mapping``).
    :param chunk_size: how many actions of each answer to execute (1 = re-query every step).
    :param instruction: override the env's instruction.
    :param send_observation: also send the student observation (protocol extension, for ``serve`` of policies).
    """

    name = "vla"
    reads = "a front-view image rendered by the env (render_front_view) and keeps per-env action chunks"

    def __init__(
        self,
        backend: Any,
        mapping: VLAActionMapping | None = None,
        chunk_size: int = 1,
        unnorm_key: str | None = None,
        instruction: str | None = None,
        send_observation: bool = False,
    ):
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.backend, self.mapping = backend, mapping or VLAActionMapping()
        self.chunk_size, self.unnorm_key, self.instruction = chunk_size, unnorm_key, instruction
        self.send_observation = send_observation
        self._queues: dict[int, deque[np.ndarray]] = {}
        self.n_queries = 0

    def reset(self, env_indices: np.ndarray) -> None:
        for i in np.asarray(env_indices, dtype=int).ravel():
            self._queues.pop(int(i), None)

    def act(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        actions = np.zeros((env.num_envs, *env.action_space.shape), dtype=np.float32)
        for i in range(env.num_envs):
            queue = self._queues.setdefault(i, deque())
            if not queue:
                image = env.env_method("render_front_view", indices=[i])[0]
                instruction = self.instruction or env.get_attr("instruction", indices=[i])[0]
                observation = observations[i] if self.send_observation else None
                chunk = self.backend.predict(image, instruction, unnorm_key=self.unnorm_key, observation=observation)
                self.n_queries += 1
                queue.extend(self.mapping.to_env(np.asarray(chunk)[: self.chunk_size]))
            actions[i] = queue.popleft()
        return actions


class OpenVLAInProcess:
    """OpenVLA loaded in this process through ``transformers`` (needs the weights and, realistically, a GPU).

    :param model_path: a local directory or hub id of an OpenVLA checkpoint (``trust_remote_code`` model).
    :param device: torch device, e.g. ``"cuda:0"``.
    :param dtype: torch dtype name for the weights (``"bfloat16"``).
    """

    def __init__(self, model_path: str, device: str = "cuda:0", dtype: str = "bfloat16", attn_implementation=None):
        if model_path.startswith((".", "/", "~")) and not Path(model_path).expanduser().is_dir():
            raise FileNotFoundError(
                f"no OpenVLA checkpoint at {model_path}: pass a local directory holding the weights (config.json, "
                "*.safetensors, the trust_remote_code modules) or a hub id on a machine with hub access"
            )
        try:
            import torch
            from transformers import AutoProcessor
        except ImportError as error:  # pragma: no cover - depends on the installed extras
            raise ImportError("OpenVLAInProcess needs `pip install sb3-symvd[vla]` (transformers)") from error
        self.device, self.torch_dtype = device, getattr(torch, dtype)
        kwargs = {"attn_implementation": attn_implementation} if attn_implementation else {}
        self.processor = AutoProcessor.from_pretrained(model_path, trust_remote_code=True)
        self.model = (
            openvla_model_class(model_path)
            .from_pretrained(
                model_path, torch_dtype=self.torch_dtype, low_cpu_mem_usage=True, trust_remote_code=True, **kwargs
            )
            .to(device)
        )

    @staticmethod
    def prompt(instruction: str) -> str:
        """The OpenVLA prompt for ``instruction`` (a trailing period is dropped, the text lower-cased at the start)."""
        text = instruction.strip().rstrip(".")
        return OPENVLA_PROMPT.format(instruction=text[:1].lower() + text[1:])

    def predict(self, image: np.ndarray, instruction: str, unnorm_key: str | None = None, observation=None):
        import torch
        from PIL import Image

        inputs = self.processor(self.prompt(instruction), Image.fromarray(np.asarray(image, dtype=np.uint8)))
        inputs = inputs.to(self.device, dtype=self.torch_dtype)
        with torch.inference_mode():
            action = self.model.predict_action(**inputs, unnorm_key=unnorm_key, do_sample=False)
        return np.asarray(action, dtype=np.float64)


def openvla_model_class(model_path: str) -> type:
    """``AutoModelForVision2Seq`` where ``transformers`` has it (< 5); otherwise the class the checkpoint's
    ``config.json`` registers for it in ``auto_map`` (OpenVLA's ``modeling_prismatic.OpenVLAForActionPrediction``),
    loaded as ``trust_remote_code``. OpenVLA's own code pins ``transformers==4.40.1``."""
    try:
        from transformers import AutoModelForVision2Seq

        return AutoModelForVision2Seq
    except ImportError:
        from transformers import AutoConfig
        from transformers.dynamic_module_utils import get_class_from_dynamic_module

    config = AutoConfig.from_pretrained(model_path, trust_remote_code=True)
    reference = (getattr(config, "auto_map", None) or {}).get("AutoModelForVision2Seq")
    if reference is None:
        raise ImportError(
            f"{model_path}: this transformers has no AutoModelForVision2Seq and the checkpoint's auto_map names no "
            "class for it; install transformers<5 (OpenVLA pins 4.40.1)"
        )
    return get_class_from_dynamic_module(reference, model_path)


# --------------------------------------------------------------------------------------------------- serving
#: A handler answers one request body (``image``, ``instruction``, ``unnorm_key``, optional ``observation``).
Handler = Callable[[dict[str, Any]], np.ndarray]


#: Bodies above this many bytes get HTTP 413 without being read (a 224 x 224 RGB image is ~0.2 MB json-numpy).
MAX_BODY_BYTES = 16 * 2**20
#: Seconds a connection may stay silent mid-request before it is dropped: a half-sent request holds no thread.
REQUEST_TIMEOUT_S = 10.0
#: Connections the listening socket queues while the server accepts (Python's default of 5 resets clients when
#: a few hundred connect at once); the kernel caps it at ``net.core.somaxconn``.
LISTEN_BACKLOG = 1024


class _ActHTTPServer(ThreadingHTTPServer):
    request_queue_size = LISTEN_BACKLOG
    daemon_threads = True


def checked_request(payload: Any) -> dict[str, Any]:
    """The request body with its fields checked (``ValueError`` naming the field otherwise): ``image`` a uint8
    ``(H, W, 3)`` array (a nested list of integers in [0, 255] is converted), ``instruction`` a string,
    ``unnorm_key`` a string or absent. ``observation`` is the handler's to check."""
    if not isinstance(payload, dict) or "image" not in payload or "instruction" not in payload:
        raise ValueError("body must be a JSON object with 'image' and 'instruction'")
    if not isinstance(payload["instruction"], str):
        raise ValueError(f"'instruction' must be a string, got {type(payload['instruction']).__name__}")
    if payload.get("unnorm_key") is not None and not isinstance(payload["unnorm_key"], str):
        raise ValueError(f"'unnorm_key' must be a string, got {type(payload['unnorm_key']).__name__}")
    image = np.asarray(payload["image"])
    integral = image.dtype == np.uint8 or (
        image.dtype.kind in "iu" and image.size and 0 <= image.min() <= image.max() <= 255
    )
    if image.ndim != 3 or image.shape[-1] != 3 or not integral:
        raise ValueError(f"'image' must be uint8 (H, W, 3), got {image.dtype} {image.shape}")
    return {**payload, "image": image.astype(np.uint8, copy=False)}


class ActServer:
    """A real HTTP server for the ``/act`` protocol on ``host:port`` (port 0 picks a free one), in a thread.

    Use as a context manager, or ``start()`` / ``stop()``; ``url`` is the base URL for ``VLAClient``.
    Bad requests (not JSON, fields failing :func:`checked_request`, or a :class:`BadRequest` from the handler: a
    field it needs is missing or malformed) get HTTP 400 with ``{"error": ...}``; no ``Content-Length`` HTTP 411; a
    body over ``max_body_bytes`` HTTP 413 (unread); a handler failure or a non-finite action HTTP 500. A connection
    silent for ``timeout`` seconds mid-request is dropped; :data:`LISTEN_BACKLOG` connections may wait to be accepted.
    """

    def __init__(
        self,
        handler: Handler,
        host: str = "127.0.0.1",
        port: int = 0,
        max_body_bytes: int = MAX_BODY_BYTES,
        timeout: float = REQUEST_TIMEOUT_S,
    ):
        require(json_numpy)  # here, not in a request thread, where it would only reset the connection
        self.handler = handler
        self.n_requests = 0
        self.max_body_bytes = max_body_bytes
        server, server_timeout = self, timeout

        class _RequestHandler(BaseHTTPRequestHandler):
            # socketserver's per-connection socket timeout: a stalled read raises, the connection is closed
            timeout = server_timeout

            def log_message(self, *args) -> None:  # quiet
                pass

            def _answer(self, status: int, text: str) -> None:
                body = text.encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_POST(self) -> None:
                if self.path.rstrip("/") != "/act":
                    return self._answer(404, json.dumps({"error": f"unknown path {self.path}; POST /act"}))
                server.n_requests += 1
                length = self.headers.get("Content-Length", "")
                if not length.isdigit():
                    self.close_connection = True
                    return self._answer(411, json.dumps({"error": "a Content-Length header is required"}))
                if int(length) > server.max_body_bytes:
                    self.close_connection = True  # the body is never read
                    limit = f"the limit of {server.max_body_bytes} bytes"
                    return self._answer(413, json.dumps({"error": f"body of {length} bytes is over {limit}"}))
                try:
                    payload = json_numpy.loads(self.rfile.read(int(length)))
                    if isinstance(payload, dict) and "encoded" in payload:
                        payload = json_numpy.loads(payload["encoded"])
                    payload = checked_request(payload)
                except (ValueError, TypeError) as error:
                    return self._answer(400, json.dumps({"error": f"bad request: {error}"}))
                try:
                    action = np.asarray(server.handler(payload), dtype=np.float32)
                except BadRequest as error:
                    return self._answer(400, json.dumps({"error": f"bad request: {error}"}))
                except Exception as error:  # noqa: BLE001 - reported to the client
                    return self._answer(500, json.dumps({"error": f"{type(error).__name__}: {error}"}))
                if not np.all(np.isfinite(action)):
                    return self._answer(500, json.dumps({"error": f"the handler's action is non-finite: {action}"}))
                self._answer(200, json_numpy.dumps(action))

        self._httpd = _ActHTTPServer((host, port), _RequestHandler)
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}"

    def start(self) -> ActServer:
        self._thread = threading.Thread(target=self._httpd.serve_forever, args=(0.05,), name="ActServer", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self._httpd.serve_forever()

    def stop(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> ActServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def vla_handler(backend: Any) -> Handler:
    """Serve a VLA backend (``OpenVLAInProcess`` or anything with ``predict(image, instruction, unnorm_key)``)."""

    def handle(payload: dict[str, Any]) -> np.ndarray:
        image = np.asarray(payload["image"])
        if image.ndim != 3 or image.shape[-1] != 3 or not np.issubdtype(image.dtype, np.number):
            raise BadRequest(f"'image' must be a numeric (H, W, 3) array, got {image.dtype} {image.shape}")
        if not isinstance(payload["instruction"], str):
            raise BadRequest(f"'instruction' must be a string, got {type(payload['instruction']).__name__}")
        return backend.predict(image.astype(np.uint8), payload["instruction"], payload.get("unnorm_key"))

    return handle


def observation_policy_handler(
    policy: Callable[[np.ndarray], np.ndarray],
    mapping: VLAActionMapping | None = None,
    observation_shape: tuple[int, ...] | None = None,
) -> Handler:
    """Serve an observation-based policy (e.g. ``PolicyTeacher(...).model.predict``); needs ``send_observation``.

    ``policy`` maps a batch of observations ``(1, *obs_shape)`` to env actions ``(1, 5)``; the answer is their
    7-d VLA form through ``mapping``. A request without ``observation``, or with one that is not a numeric array
    of ``observation_shape`` (when given), is a :class:`BadRequest` (HTTP 400).
    """
    mapping = mapping or VLAActionMapping()

    def handle(payload: dict[str, Any]) -> np.ndarray:
        if "observation" not in payload:
            raise BadRequest(
                "this server serves an observation-based policy: send 'observation' (VLATeacher(send_observation="
                "True), or send_observation: true in a vla_http teacher spec)"
            )
        try:
            observation = np.asarray(payload["observation"], dtype=np.float32)
        except (TypeError, ValueError):
            shown = str(payload["observation"])[:80]
            raise BadRequest(f"'observation' must be a numeric array, got {shown!r}") from None
        if observation_shape is not None and observation.shape != tuple(observation_shape):
            raise BadRequest(f"'observation' must have shape {tuple(observation_shape)}, got {observation.shape}")
        actions = np.asarray(policy(observation[None]))
        return mapping.to_vla(actions.reshape(-1, actions.shape[-1])[:1])

    return handle


def env_planner_handler(env: Any, mapping: VLAActionMapping | None = None, chunk_size: int = 1) -> Handler:
    """A planner-backed stand-in for a VLA: answers with ``env.unwrapped.planner_action()`` in 7-d form.

    ``env`` is the very environment the client steps (same process), so the answer matches its current state; the
    chunk repeats the planner's action ``chunk_size`` times (a planner cannot see its future states).
    """
    mapping = mapping or VLAActionMapping()

    def handle(payload: dict[str, Any]) -> np.ndarray:
        action = np.asarray(env.unwrapped.planner_action(), dtype=np.float64)
        return np.repeat(mapping.to_vla(action)[None], chunk_size, axis=0)

    return handle
