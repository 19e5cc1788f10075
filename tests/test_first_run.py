"""The first run a new user makes: ``SymVDSAC("EquiCnnPolicy", "symvd/BlockReaching-v0")`` builds without SB3's
replay-buffer memory warning, says on a CPU once what the paper-sized network costs and which keyword gives the CPU
preset, and shows the demonstration phase at ``verbose=1``."""

import logging
import warnings

import gymnasium as gym
import pytest

from sb3_symvd import SymVDSAC
from sb3_symvd.symvd_sac import symvd_sac

CPU_NOTE_LOGGER = "sb3_symvd.symvd_sac.symvd_sac"


def test_the_one_line_default_allocates_no_paper_sized_buffer_and_warns_nothing(caplog):
    """SB3 checks the memory of the rows it allocates at construction (with psutil installed): 100k 128x128x2
    float32 observations and next observations are 26 GB. The constructor now allocates one row; ``learn`` sizes it."""
    pytest.importorskip("psutil")  # SB3's check needs it (the test extra installs it)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = SymVDSAC("EquiCnnPolicy", "symvd/BlockReaching-v0")
    assert model.replay_buffer.buffer_size == 1 and model.replay_buffer.max_buffer_size == 100_000
    assert model.replay_buffer.nbytes < 10**6
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def _paper_sized(**kwargs):
    env = gym.make("symvd/BlockReaching-v0", max_episode_steps=2)  # 128x128, the package default
    return SymVDSAC("EquiCnnPolicy", env, learning_starts=100, n_demo_episodes=2, device="cpu", **kwargs)


def test_on_a_cpu_the_paper_sized_network_is_noted_once_with_the_cpu_preset(caplog, monkeypatch):
    monkeypatch.setattr(symvd_sac, "_cpu_note_given", False)
    model = _paper_sized()
    with caplog.at_level(logging.WARNING, logger=CPU_NOTE_LOGGER):
        model.learn(2)
        model.learn(2, reset_num_timesteps=False)
    notes = [r.getMessage() for r in caplog.records if "paper-sized EquiCnnPolicy" in r.getMessage()]
    assert len(notes) == 1
    assert "seconds per update" in notes[0] and "policy_kwargs={'n_hidden': 32, 'encoder': 'strided'}" in notes[0]


def test_the_cpu_preset_network_gets_no_note(caplog, monkeypatch):
    monkeypatch.setattr(symvd_sac, "_cpu_note_given", False)
    model = _paper_sized(policy_kwargs=dict(n_hidden=32, encoder="strided"))
    with caplog.at_level(logging.WARNING, logger=CPU_NOTE_LOGGER):
        model.learn(2)
    assert not [r for r in caplog.records if "paper-sized" in r.getMessage()]


def test_verbose_announces_the_demonstrations_before_playing_them(capsys):
    env = gym.make("symvd/BlockReaching-v0", obs_size=16, max_episode_steps=3)
    model = SymVDSAC("EquiCnnPolicy", env, n_demo_episodes=2, learning_starts=100, verbose=1)
    model.learn(2)
    out = capsys.readouterr().out
    announce = out.index("Collecting 2 demonstration episodes of ")
    assert "(at most 6 env steps) before learning" in out
    assert announce < out.index("mean reward")  # the summary after them
