"""LeRobot v3 export of teacher episodes: layout, metadata, and a round trip through the files."""

import json

import gymnasium as gym
import numpy as np
import pytest
from toy_env import ToyReachGraspEnv

from sb3_symvd.teachers import ImperfectTeacher, PlannerTeacher, VLAActionMapping, make_seeded_vec_env
from sb3_symvd.teachers.export import IMAGE_KEY, export_lerobot, read_lerobot


class FrontView(gym.Wrapper):
    """The toy env with a front view (a colour picture of its state) and an instruction."""

    instruction = "Grasp the block."

    def render_front_view(self) -> np.ndarray:
        env = self.env.unwrapped
        image = np.zeros((24, 32, 3), dtype=np.uint8)
        image[..., 0] = np.uint8(255 * env.z)
        image[..., 1] = np.uint8(127 * (1 + env.gripper[0]))
        image[..., 2] = np.random.default_rng(env.steps).integers(0, 255, (24, 32), dtype=np.uint8)
        return image


def test_export_round_trip(tmp_path):
    env = make_seeded_vec_env(lambda: FrontView(ToyReachGraspEnv()), n_envs=1, seed=0)
    info = export_lerobot(ImperfectTeacher(epsilon=0.3, seed=1), env, tmp_path / "ds", n_episodes=6, fps=10)
    for relative in (
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
    ):
        assert (tmp_path / "ds" / relative).is_file(), relative
    data = read_lerobot(tmp_path / "ds")
    frames, episodes = data["frames"], data["episodes"]
    assert info["codebase_version"] == "v3.0" and data["info"]["total_episodes"] == 6 == len(episodes)
    assert data["tasks"] == {"Grasp the block.": 0} and list(episodes["tasks"].iloc[0]) == ["Grasp the block."]
    assert len(frames) == info["total_frames"] == episodes["length"].sum()
    assert info["features"][IMAGE_KEY]["shape"] == [24, 32, 3]

    # replay the same episodes: images, actions and boundaries must match what was written
    replay_env = make_seeded_vec_env(lambda: FrontView(ToyReachGraspEnv()), n_envs=1, seed=0)
    teacher, obs = ImperfectTeacher(epsilon=0.3, seed=1), replay_env.reset()
    teacher.reset(np.arange(1))  # as the exporter does at the start
    mapping = VLAActionMapping()
    for _, episode in episodes.iterrows():
        rows = frames.iloc[episode["dataset_from_index"] : episode["dataset_to_index"]]
        assert (rows["episode_index"] == episode["episode_index"]).all()
        assert list(rows["frame_index"]) == list(range(episode["length"]))
        np.testing.assert_allclose(rows["timestamp"], np.arange(episode["length"]) / 10, atol=1e-6)
        for t, (_, row) in enumerate(rows.iterrows()):
            np.testing.assert_array_equal(row[IMAGE_KEY], replay_env.env_method("render_front_view")[0])
            action = teacher.act(replay_env, obs)
            np.testing.assert_allclose(row["env_action"], action[0], atol=1e-6)
            np.testing.assert_allclose(row["action"], mapping.to_vla(action[0]), atol=1e-6)
            obs, _, dones, _ = replay_env.step(action)
            assert row["next.done"][0] == dones[0] == (t == episode["length"] - 1)
        teacher.reset(np.arange(1))
    stats = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    np.testing.assert_allclose(stats["env_action"]["mean"], np.stack(frames["env_action"]).mean(axis=0), atol=1e-5)
    assert np.asarray(stats[IMAGE_KEY]["mean"]).shape == (3, 1, 1)
    with pytest.raises(FileExistsError):
        export_lerobot(PlannerTeacher(), env, tmp_path / "ds", n_episodes=1)


def test_export_only_successes(tmp_path):
    env = make_seeded_vec_env(lambda: FrontView(ToyReachGraspEnv()), n_envs=1, seed=0)
    export_lerobot(ImperfectTeacher(epsilon=0.7), env, tmp_path / "ok", n_episodes=4, only_successes=True)
    frames = read_lerobot(tmp_path / "ok", decode_images=False)["frames"]
    last = frames.groupby("episode_index").tail(1)
    assert len(last) == 4 and all(s[0] for s in last["next.success"])
