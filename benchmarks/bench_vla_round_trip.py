"""Per-step cost of a TinyVLA teacher in-process against the same model behind ``/act`` in its own process.

Starts ``python -m sb3_symvd.teachers serve --tiny-vla CHECKPOINT`` on a free localhost port (one thread, as the
sweeps run), then drives one env with the model's own labels and, at every step, times on the same front view:
the render (``render_front_view``, paid by both paths), the in-process ``TinyVLA.predict`` and the HTTP
``VLAClient.predict`` (json-numpy encoding of the 224x224x3 image, the round trip, the server's predict, decoding);
it checks that both answers are identical. Prints the medians (ms) as JSON.

    OMP_NUM_THREADS=1 python benchmarks/bench_vla_round_trip.py                       # the committed pulling teacher
    OMP_NUM_THREADS=1 python benchmarks/bench_vla_round_trip.py --checkpoint m.pt --env symvd/DrawerOpening-v0

Without a checkpoint at ``--checkpoint`` an untrained TinyVLA of the default size is saved to a temporary file
and timed (the cost does not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sb3_symvd.teachers import VLAActionMapping, VLAClient, make_seeded_vec_env
from sb3_symvd.teachers.tiny_vla import DEFAULT_UNNORM_KEY, TinyVLA


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default="results/vla_baseline/teacher/block_pulling/tiny_vla.pt")
    parser.add_argument("--env", default="symvd/BlockPulling-v0")
    parser.add_argument("--steps", type=int, default=200, help="steps timed")
    args = parser.parse_args()

    checkpoint = Path(args.checkpoint)
    if not checkpoint.is_file():
        stats = {"min": [-0.05] * 3 + [0.0, 0.0, -0.8, 0.0], "max": [0.05] * 3 + [0.0, 0.0, 0.8, 1.0]}
        checkpoint = TinyVLA.for_dataset({DEFAULT_UNNORM_KEY: stats}).save(Path(tempfile.mkdtemp()) / "untrained.pt")
    model, mapping = TinyVLA.load(checkpoint), VLAActionMapping()
    port = _free_port()
    command = [sys.executable, "-m", "sb3_symvd.teachers", "serve", "--tiny-vla", str(checkpoint)]
    server = subprocess.Popen(
        [*command, "--port", str(port)], stdout=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    try:
        assert "serving TinyVLA" in server.stdout.readline()
        client = VLAClient(f"http://127.0.0.1:{port}")
        env = make_seeded_vec_env(args.env, 1, 0, {"obs_size": 64, "max_episode_steps": 50})
        instruction = env.get_attr("instruction")[0]
        env.reset()
        times: dict[str, list[float]] = {"render": [], "in_process": [], "http": []}
        for _ in range(args.steps):
            start = time.perf_counter()
            image = env.env_method("render_front_view")[0]
            times["render"].append(time.perf_counter() - start)
            start = time.perf_counter()
            local = model.predict(image, instruction)
            times["in_process"].append(time.perf_counter() - start)
            start = time.perf_counter()
            remote = client.predict(image, instruction)
            times["http"].append(time.perf_counter() - start)
            if not np.array_equal(local, remote):
                raise AssertionError(f"different labels: in-process {local}, over HTTP {remote}")
            env.step(mapping.to_env(local))
    finally:
        server.terminate()
        server.wait(10)
    medians = {f"{name}_ms": round(1e3 * float(np.median(values)), 2) for name, values in times.items()}
    medians["http_overhead_ms"] = round(medians["http_ms"] - medians["in_process_ms"], 2)
    record = {"checkpoint": str(checkpoint), "env": args.env, "steps": args.steps, "identical_labels": True}
    print(json.dumps({**record, **medians}, indent=2))


if __name__ == "__main__":
    main()
