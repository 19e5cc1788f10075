"""The ``/act`` server's limits, over real sockets on localhost: body size, stalled clients, backlog, validation."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from sb3_symvd.teachers import ActServer

json_numpy = pytest.importorskip("json_numpy")
requests = pytest.importorskip("requests")

IMAGE = np.zeros((8, 8, 3), dtype=np.uint8)


def raw_exchange(url: str, request: bytes, timeout: float = 10.0) -> bytes:
    """Send ``request`` on a fresh connection and read until the server closes it."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=timeout) as connection:
        connection.sendall(request)
        chunks = []
        while chunk := connection.recv(65536):
            chunks.append(chunk)
    return b"".join(chunks)


def post(url: str, body: dict) -> requests.Response:
    return requests.post(url + "/act", data=json_numpy.dumps(body), timeout=10)


def test_a_body_over_the_limit_gets_413_unread_and_the_server_goes_on():
    with ActServer(lambda payload: np.zeros(7), max_body_bytes=1_000) as server:
        # a 50 MB body announced, never sent: the answer comes at once, nothing is read
        start = time.perf_counter()
        answer = raw_exchange(server.url, b"POST /act HTTP/1.1\r\nHost: x\r\nContent-Length: 50000000\r\n\r\n")
        assert time.perf_counter() - start < 5
        assert answer.startswith(b"HTTP/1.0 413") and b"over the limit of 1000 bytes" in answer
        no_length = raw_exchange(server.url, b"POST /act HTTP/1.1\r\nHost: x\r\n\r\n")
        assert no_length.startswith(b"HTTP/1.0 411")
        assert post(server.url, {"image": IMAGE, "instruction": "grasp"}).status_code == 200


def test_a_stalled_client_is_dropped_after_the_timeout_and_holds_no_thread():
    with ActServer(lambda payload: np.zeros(7), timeout=0.5) as server:
        host, port = server.url.removeprefix("http://").split(":")
        baseline = threading.active_count()
        stalled = [socket.create_connection((host, int(port)), timeout=10) for _ in range(20)]
        for connection in stalled:  # headers promise 100 bytes, 10 arrive
            connection.sendall(b'POST /act HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\n{"image":')
        deadline = time.monotonic() + 10
        while threading.active_count() > baseline and time.monotonic() < deadline:
            time.sleep(0.1)
        assert threading.active_count() <= baseline, "stalled requests still hold server threads"
        assert all(connection.recv(1) == b"" for connection in stalled)  # closed by the server
        for connection in stalled:
            connection.close()


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({"image": IMAGE, "instruction": 3}, "'instruction' must be a string, got int"),
        ({"image": IMAGE, "instruction": "grasp", "unnorm_key": 1}, "'unnorm_key' must be a string"),
        ({"image": IMAGE.astype(np.float32), "instruction": "grasp"}, "'image' must be uint8 (H, W, 3), got float32"),
        ({"image": np.zeros((8, 8), np.uint8), "instruction": "grasp"}, "got uint8 (8, 8)"),
        ({"image": [[[300, 0, 0]]], "instruction": "grasp"}, "got int64 (1, 1, 3)"),
        ({"image": IMAGE}, "body must be a JSON object with 'image' and 'instruction'"),
    ],
)
def test_malformed_requests_get_400_naming_the_field(body, message):
    seen = []
    with ActServer(lambda payload: seen.append(payload) or np.zeros(7)) as server:
        answer = post(server.url, body)
    assert answer.status_code == 400 and message in answer.json()["error"]
    assert seen == []  # the handler never saw it


def test_an_image_sent_as_a_plain_list_reaches_the_handler_as_uint8():
    seen = []
    with ActServer(lambda payload: seen.append(payload["image"]) or np.zeros(7)) as server:
        answer = requests.post(server.url + "/act", json={"image": IMAGE.tolist(), "instruction": "grasp"}, timeout=10)
    assert answer.status_code == 200
    assert seen[0].dtype == np.uint8 and seen[0].shape == (8, 8, 3)


def test_a_non_finite_action_is_answered_500_with_the_reason():
    with ActServer(lambda payload: np.array([0.0, np.nan, 0, 0, 0, 0, 1])) as server:
        answer = post(server.url, {"image": IMAGE, "instruction": "grasp"})
    assert answer.status_code == 500 and "action is non-finite" in answer.json()["error"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_200_concurrent_plain_http_clients_are_all_answered():
    """200 threads, released together, each one plain ``requests.post`` (no session, no retry): no reset."""
    n_clients = 200
    barrier = threading.Barrier(n_clients)
    results: list[object] = [None] * n_clients
    body = json_numpy.dumps({"image": IMAGE, "instruction": "grasp"})

    def client(i: int, url: str) -> None:
        barrier.wait(timeout=60)
        try:
            results[i] = requests.post(url + "/act", data=body, timeout=60).status_code
        except requests.RequestException as error:
            results[i] = repr(error)

    with ActServer(lambda payload: np.zeros(7)) as server:
        threads = [threading.Thread(target=client, args=(i, server.url)) for i in range(n_clients)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=120)
        assert server.n_requests == n_clients
    failures = [r for r in results if r != 200]
    assert not failures, f"{len(failures)} of {n_clients} not answered: {failures[:3]}"
