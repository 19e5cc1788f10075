"""The paper's configurations, experiments, tasks and compute presets, defined once.

A *configuration* is one student recipe (policy, distillation loss, lambda schedule); an *experiment* is the set of
configurations drawn in one figure of the paper; a *preset* fixes the compute-dependent settings (image size, steps,
network width, buffer) so that the same experiment runs on a 2-core CPU (``cpu``) or at the paper's scale (``paper``).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Any

from sb3_symvd.common.hyperparams import check_value_ranges
from sb3_symvd.envs import TASK_TABLE
from sb3_symvd.experiments.networks import PlainCnnExtractor
from sb3_symvd.symvd_sac.policies import CPU_PRESET_POLICY_KWARGS


@dataclass(frozen=True)
class Configuration:
    """One student recipe of the paper.

    :param label: the name used in the paper's legends.
    :param policy: SB3 policy alias (``"CnnPolicy"`` or ``"EquiCnnPolicy"``).
    :param distill: ``"none"``, ``"naive"`` (all action dims), ``"symmetric"`` (invariant dims only), ``"orbit"``
        (all action dims of the teacher's orbit average) or ``"orbit_planar"`` (the orbit average on the planar
        dims, the teacher's own action on the invariant ones).
    :param lambda_schedule: ``"pd"`` (adaptive, eq. adaptive) or ``"constant"`` (lambda = lambda_init).
    :param algo_kwargs: further ``SymVDSAC`` arguments of this recipe (a labelled variant, e.g. ``demo_bc=True``).
    """

    label: str
    policy: str
    distill: str
    lambda_schedule: str = "pd"
    algo_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def equivariant(self) -> bool:
        return self.policy == "EquiCnnPolicy"


#: The paper's configurations. The naive ones use the same adaptive lambda as SymVD, so that (2) vs (3) vs (4)
#: differ only in loss and architecture ("all other settings are kept identical"); ``naive_constant`` is the
#: lambda = 1 baseline of the adaptive-vs-constant ablation.
CONFIGURATIONS: dict[str, Configuration] = {
    "sac": Configuration("SAC (NoDistill+NonEqui)", "CnnPolicy", "none"),
    "naive": Configuration("NaiveDistill+NonEqui", "CnnPolicy", "naive", "pd"),
    "symvd": Configuration("SymVD", "EquiCnnPolicy", "symmetric", "pd"),
    "naive_equi": Configuration("NaiveDistill+Equi", "EquiCnnPolicy", "naive", "pd"),
    "naive_constant": Configuration("NaiveDistill+NonEqui, constant lambda=1", "CnnPolicy", "naive", "constant"),
    "orbit": Configuration("OrbitDistill+Equi", "EquiCnnPolicy", "orbit", "pd"),
    "orbit_planar": Configuration("OrbitPlanarDistill+Equi", "EquiCnnPolicy", "orbit_planar", "pd"),
    # the reference-budget controls (not in the paper): the equivariant student without distillation (still
    # pre-filled with the same demonstrations), and two labelled variants of SymVD's demonstration protocol
    "equi_sac": Configuration("Equi-SAC (NoDistill+Equi)", "EquiCnnPolicy", "none"),
    "symvd_success_demos": Configuration(
        "SymVD, successful demos only", "EquiCnnPolicy", "symmetric", "pd", {"demo_filter": "success"}
    ),
    "symvd_demo_bc": Configuration(
        "SymVD + full-action BC on demo rows", "EquiCnnPolicy", "symmetric", "pd", {"demo_bc": True}
    ),
}

#: One figure of the paper each: which configurations it compares.
EXPERIMENTS: dict[str, tuple[str, ...]] = {
    "distillation": ("sac", "naive", "symvd", "naive_equi"),  # Fig. "results": lightweight teachers, 4 configs
    "adaptive": ("naive", "naive_constant"),  # Fig. "adaptive_results": adaptive vs constant lambda on plain SAC
    # the controlled teacher-bias comparison (not in the paper): the same students distil a world-frame-biased and
    # an orientation-biased planner (presets cpu_world_bias and cpu), to see when the mask matters and when the
    # architecture does
    "teacher_bias": ("naive", "naive_equi", "symvd"),
    # issue 15 (not in the paper): the three losses into the same equivariant student, with the learned teachers
    # (preset cpu_lightweight) and with them biased in the world frame (cpu_lightweight_world_bias)
    "orbit": ("orbit", "orbit_planar", "symvd", "naive_equi"),
    # the reference budget (preset ``reference``): phase 0 diagnoses SymVD's protocol against the control and two
    # variants of its demonstrations; phase 1 is the comparison itself, the paper's protocol as written
    # (``reference``), then the phase-0 variants that changed the outcome (both: every seed of each ended above every
    # SymVD seed on block pulling) as extra, labelled configurations (``reference_variants``, swept after it)
    "reference_phase0": ("symvd", "equi_sac", "symvd_success_demos", "symvd_demo_bc"),
    "reference": ("naive", "naive_equi", "symvd", "orbit_planar", "equi_sac"),
    "reference_variants": ("symvd_success_demos", "symvd_demo_bc"),
    # the paper's baseline experiment (Fig. results2): a VLA-style teacher on the front view, served over /act
    # (preset cpu_vla); the orbit configurations do not apply to it (plan.check_orbit_teachers)
    "vla_baseline": ("sac", "naive", "symvd", "naive_equi"),
}

#: Task name -> Gymnasium id, paper teacher reward (Appendix table): views of ``sb3_symvd.envs.TASK_TABLE``.
TASKS: dict[str, str] = {task.key: task.id for task in TASK_TABLE.values()}
PAPER_TEACHER_REWARD: dict[str, float] = {task.key: task.paper_teacher_reward for task in TASK_TABLE.values()}


@dataclass(frozen=True)
class Preset:
    """Compute-dependent settings shared by every configuration of a sweep.

    ``algo_kwargs`` go to ``SymVDSAC`` unchanged (SB3 names); ``cnn_policy_kwargs`` / ``equi_policy_kwargs`` are the
    ``policy_kwargs`` of the non-equivariant and the equivariant student; ``teacher`` is the default
    ``sb3_symvd.teachers.make_teacher`` spec (``None``: every task needs its own) and ``teachers`` maps task names
    to their own (calibrated or learned) specs. ``task_timesteps`` maps task names to their own budget
    (``total_timesteps`` for the others; :meth:`for_task`).
    """

    total_timesteps: int
    eval_freq: int = 500  # env steps between evaluations (paper: every 500 training steps)
    n_eval_episodes: int = 10
    n_envs: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    cnn_policy_kwargs: dict[str, Any] = field(default_factory=dict)
    equi_policy_kwargs: dict[str, Any] = field(default_factory=dict)
    teacher: dict[str, Any] | None = field(default_factory=lambda: {"kind": "planner"})
    teachers: dict[str, dict[str, Any]] = field(default_factory=dict)
    n_final_eval_episodes: int = 20  # episodes per split for the generalisation test (and of ``final_eval``)
    task_timesteps: dict[str, int] = field(default_factory=dict)
    checkpoint_freq: int = 0  # env steps between resumable checkpoints (a multiple of eval_freq; 0: none)
    final_eval: bool = False  # after training, evaluate n_final_eval_episodes on the training distribution

    def __post_init__(self) -> None:
        # run lengths and counts (VALUE_RANGES), also of every with_overrides copy
        check_value_ranges({f.name: getattr(self, f.name) for f in dataclasses.fields(self)}, "preset")
        if self.checkpoint_freq and self.checkpoint_freq % self.eval_freq:
            # a checkpoint follows an evaluation, so that a resumed run's rows go on from one
            raise ValueError(
                f"checkpoint_freq must be a multiple of eval_freq ({self.eval_freq} env steps), "
                f"got {self.checkpoint_freq}"
            )

    def teacher_for(self, task: str) -> dict[str, Any]:
        """The teacher spec of ``task``; ``ValueError`` when the preset has none for it."""
        if task in self.teachers:
            return dict(self.teachers[task])
        if self.teacher is None:
            raise ValueError(
                f"this preset has no teacher for task {task!r} (it has teachers for {sorted(self.teachers)}); "
                f"pass one with --set teachers.{task}='{{...}}'"
            )
        return dict(self.teacher)

    def for_task(self, task: str) -> Preset:
        """The settings of one run on ``task``: its own budget from ``task_timesteps`` as ``total_timesteps``
        (the table itself is dropped from the copy: a run has one budget)."""
        if not self.task_timesteps:
            return self
        total = self.task_timesteps.get(task, self.total_timesteps)
        return dataclasses.replace(self, total_timesteps=total, task_timesteps={})

    def with_overrides(self, overrides: dict[str, Any]) -> Preset:
        """A copy with ``overrides`` applied; dotted keys reach into dict fields (``algo_kwargs.batch_size``)."""
        known = {f.name for f in dataclasses.fields(self)}
        changes: dict[str, Any] = {}
        for key, value in overrides.items():
            head, _, rest = key.partition(".")
            if head not in known:
                raise ValueError(f"Unknown preset setting {head!r} in {key!r}; expected one of {sorted(known)}")
            if rest:
                current = changes.get(head, getattr(self, head))
                if not isinstance(current, dict):
                    raise ValueError(f"Preset setting {head!r} is not a dict, so {key!r} cannot reach into it")
                changes[head] = {**current, rest: value}
            else:
                changes[head] = value
        return dataclasses.replace(self, **changes)


def cnn_policy_kwargs(n_hidden: int, encoder: str = "reference") -> dict[str, Any]:
    """``CnnPolicy`` kwargs of the non-equivariant student matching an equivariant one of ``n_hidden`` fields:
    the same encoder layers with plain convolutions (:class:`PlainCnnExtractor`) and the same head widths."""
    return {
        "features_extractor_class": PlainCnnExtractor,
        "features_extractor_kwargs": {"n_hidden": n_hidden, "encoder": encoder},
        "net_arch": {"pi": [], "qf": [4 * n_hidden]},
    }


#: SAC settings of the reference Equi-SAC shared by both presets (initial temperature 0.01, target entropy -5).
SAC_KWARGS: dict[str, Any] = {
    "learning_rate": 1e-3,
    "batch_size": 64,
    "gamma": 0.99,
    "tau": 0.01,
    "train_freq": 1,
    "gradient_steps": 1,
    "learning_starts": 0,
    "ent_coef": "auto_0.01",
    "target_entropy": -5.0,
    "n_demo_episodes": 100,
}

#: Every task's default teacher (``TaskInfo.default_teacher``): its calibrated imperfect planner (a
#: symmetry-breaking, orientation-dependent planar bias, ~0.4 at calibration), else the uncalibrated
#: ``sb3_symvd.envs.UNCALIBRATED_TEACHER``. It is what ``SymVDSAC`` distils from on that task without a ``teacher``
#: argument, and so what the ``cpu`` and ``paper`` presets give it (not the preset's fallback planner, which is
#: perfect). The runs re-measure each on their own demonstration episodes (``teacher_reward`` in the CSV); calibrate
#: another with ``sb3_symvd.teachers.calibrate`` and pass ``--set teachers.<task>='{...}'``.
TASK_DEFAULT_TEACHERS: dict[str, dict[str, Any]] = {task.key: task.default_teacher for task in TASK_TABLE.values()}


def _paper_preset() -> Preset:
    """The paper's scale (BulletArm / equi_rl defaults): 128x128 images, 5 envs, n = 64 fields, 20k steps."""
    return Preset(
        total_timesteps=20_000,
        n_envs=5,
        n_eval_episodes=10,
        env_kwargs={"obs_size": 128},
        algo_kwargs={**SAC_KWARGS, "buffer_size": 100_000},
        cnn_policy_kwargs=cnn_policy_kwargs(64),
        equi_policy_kwargs={"n_hidden": 64, "encoder": "reference"},
        teachers=dict(TASK_DEFAULT_TEACHERS),
        n_final_eval_episodes=100,
    )


def _cpu_preset() -> Preset:
    """What a shared 2-core CPU affords (the README's sweep): 64x64 images, the strided (NatureCNN-budget) C4 encoder
    with n = 32 fields and its plain twin, 50-step episodes, 25 demonstration episodes, 300 env steps with an
    evaluation every 100 (the paper: 100 demonstrations, 128x128, 10k-20k steps, every 500)."""
    return Preset(
        total_timesteps=300,
        n_envs=1,
        eval_freq=100,
        n_eval_episodes=10,
        env_kwargs={"obs_size": 64, "max_episode_steps": 50},
        algo_kwargs={**SAC_KWARGS, "buffer_size": 20_000, "n_demo_episodes": 25},
        cnn_policy_kwargs=cnn_policy_kwargs(CPU_PRESET_POLICY_KWARGS["fast"]["n_hidden"], "strided"),
        equi_policy_kwargs=dict(CPU_PRESET_POLICY_KWARGS["fast"]),
        teachers=dict(TASK_DEFAULT_TEACHERS),
        n_final_eval_episodes=20,
    )


#: Where the learned lightweight teachers are committed (``results/teachers/README.md``), relative to the repository
#: root (run sweeps from there), and the command that trains a missing one.
LEARNED_TEACHERS_DIR = "results/teachers"
LEARNED_TEACHER_COMMAND = (
    "OMP_NUM_THREADS=1 python -m sb3_symvd.teachers train-all --out results/teachers --tasks {task}"
)


def learned_teacher(task: str, method: str = "td3bc", root: str = LEARNED_TEACHERS_DIR) -> dict[str, Any]:
    """The ``make_teacher`` spec of ``task``'s learned teacher, ``<root>/<task>/<method>.zip`` (not checked here:
    ``plan.check_teachers`` does, before any run)."""
    return {"kind": "policy", "path": f"{root}/{task}/{method}.zip", "algo": method}


#: Env steps per run of the seven-task experiment (preset ``cpu_lightweight``), per task: what the shared 2-core CPU
#: affords, longer for the tasks with more stages (expert steps in DESIGN.md section 6: reaching 3, picking 6,
#: pulling 7, pushing 7.75, drawer 9, in-bowl 11.25, stacking 12.25). Block reaching separated by 1,500 steps
#: in the committed run (``results/cpu_reaching_1500``).
SEVEN_TASK_TIMESTEPS: dict[str, int] = {
    "block_pulling": 3000,
    "drawer_opening": 3000,
    "block_stacking": 4000,
    "block_reaching": 1500,
    "block_pushing": 3000,
    "block_in_bowl": 4000,
    "object_picking": 3000,
}


def _cpu_lightweight_preset() -> Preset:
    """The seven-task experiment with the paper's lightweight teachers: the CPU preset with each task's learned
    teacher (``results/teachers``; no fallback teacher), the paper's 100 demonstration episodes, the per-task
    budgets of :data:`SEVEN_TASK_TIMESTEPS` and an evaluation every 250 env steps over 10 episodes."""
    teachers = {task: learned_teacher(task) for task in TASKS}
    return _cpu_with_task_teachers(teachers, 3000, task_timesteps=dict(SEVEN_TASK_TIMESTEPS))


def _cpu_with_task_teachers(teachers: dict[str, Any], total_timesteps: int, **changes: Any) -> Preset:
    """The CPU preset with one teacher per task (``teacher=None``: no fallback for other tasks), the paper's 100
    demonstration episodes, ``total_timesteps`` env steps and an evaluation every 250."""
    cpu = _cpu_preset()
    return dataclasses.replace(
        cpu,
        total_timesteps=total_timesteps,
        eval_freq=250,
        algo_kwargs={**cpu.algo_kwargs, "n_demo_episodes": 100},
        teacher=None,
        teachers=teachers,
        **changes,
    )


def _noisy_biased_planner(bias: list[float], bias_scale: float, bias_mode: str) -> dict[str, Any]:
    return {
        "kind": "imperfect_planner",
        "noise_std": 0.3,
        "bias": bias,
        "bias_scale": bias_scale,
        "bias_mode": bias_mode,
    }


#: The two teachers of the controlled teacher-bias comparison (experiment ``teacher_bias``), per task: the planner with
#: Gaussian action noise 0.3 (without it a world-frame bias's reward is a cliff) and a planar bias calibrated to ~0.4
#: by ``results/seven_task_teacher_bias/calibrate.py`` (its JSON: 100 calibration and 100 fresh episodes), in the
#: world frame (orbit average zero) or in the frame of the planner's move (orbit average b / 2).
BIAS_TEACHERS: dict[str, dict[str, dict[str, Any]]] = {
    "world": {"block_reaching": _noisy_biased_planner([1.0, 0.0], 0.6, "world")},  # 0.41, fresh 0.40
    "orientation": {"block_reaching": _noisy_biased_planner([0.0, 1.0], 4.375, "orientation")},  # 0.40, fresh 0.49
}


def _teacher_bias_preset(mode: str) -> Preset:
    """One arm of the teacher-bias comparison: the CPU preset with the ``mode`` teachers of :data:`BIAS_TEACHERS`
    (no fallback teacher), 100 demonstration episodes, 1,500 env steps, an evaluation every 250."""
    return _cpu_with_task_teachers({task: dict(spec) for task, spec in BIAS_TEACHERS[mode].items()}, 1500)


#: The constant world-frame planar drift ``(b_x, b_y)`` of the orbit experiment's biased teachers (action units). On
#: block reaching it takes the learned teacher from 0.51 to 0.36 over the same 100 episodes and never meets the box's
#: clip (0.5 takes it to 0.01): ``results/orbit/measure_teacher.py``, its JSONs in ``results/orbit``.
LIGHTWEIGHT_WORLD_BIAS: tuple[float, float] = (0.2, 0.0)


def _cpu_lightweight_world_bias_preset() -> Preset:
    """The seven-task preset with each learned teacher drifting by :data:`LIGHTWEIGHT_WORLD_BIAS` in the world frame
    (``WorldBiasTeacher``): still a teacher of the student's observation, so ``distill="orbit"`` can average it, and
    the average drops the drift exactly wherever the action box does not clip it."""
    lightweight = _cpu_lightweight_preset()
    teachers = {
        task: {"kind": "world_bias", "teacher": spec, "bias": list(LIGHTWEIGHT_WORLD_BIAS)}
        for task, spec in lightweight.teachers.items()
    }
    return dataclasses.replace(lightweight, teachers=teachers)


#: The reference harness's budget (BulletArm's equivariant SAC baseline, ``equi_rl/utils/parameters.py``): 5 envs with
#: one gradient update per vector step, 10,000 updates, an evaluation every 500 updates.
REFERENCE_N_ENVS = 5
REFERENCE_UPDATES = 10_000
REFERENCE_EVAL_UPDATES = 500
REFERENCE_CHECKPOINT_UPDATES = 2_000


def _reference_preset() -> Preset:
    """The reference harness's budget with the CPU preset's networks (64x64 heightmaps, the strided n = 32 C4
    encoder and its plain twin; the harness uses 128x128 and n = 64) and each task's learned teacher:
    :data:`REFERENCE_N_ENVS` envs, :data:`REFERENCE_UPDATES` updates (one per vector step, so 50,000 env steps), an
    evaluation over 20 episodes every :data:`REFERENCE_EVAL_UPDATES` updates, a final one over 100, the paper's 100
    demonstration episodes and a checkpoint every :data:`REFERENCE_CHECKPOINT_UPDATES` updates. The buffer (the
    harness's 100,000 transitions) stores each frame once, in float16, so that two runs fit in memory beside each
    other. ``total_timesteps`` and ``eval_freq`` count env steps, as everywhere in SB3."""
    lightweight = _cpu_lightweight_preset()
    steps = REFERENCE_N_ENVS  # env steps per update
    return dataclasses.replace(
        lightweight,
        total_timesteps=REFERENCE_UPDATES * steps,
        task_timesteps={},
        n_envs=REFERENCE_N_ENVS,
        eval_freq=REFERENCE_EVAL_UPDATES * steps,
        n_eval_episodes=20,
        n_final_eval_episodes=100,
        final_eval=True,
        checkpoint_freq=REFERENCE_CHECKPOINT_UPDATES * steps,
        algo_kwargs={
            **lightweight.algo_kwargs,
            "buffer_size": 100_000,
            "optimize_memory_usage": True,
            "replay_buffer_kwargs": {"obs_storage": "float16"},
        },
    )


#: The VLA baseline's teachers: each task's TinyVLA (``python -m sb3_symvd.teachers train-vla``), served by
#: ``python -m sb3_symvd.teachers serve --tiny-vla <VLA_TEACHERS_DIR>/<task>/tiny_vla.pt --port <port>`` on
#: localhost (``results/vla_baseline/run_all.sh`` starts them), one port per task.
VLA_TEACHERS_DIR = "results/vla_baseline/teacher"
VLA_TEACHER_PORTS: dict[str, int] = {"block_pulling": 8761, "drawer_opening": 8762}


def _vla_teachers() -> dict[str, dict[str, Any]]:
    """Each task's TinyVLA teacher over HTTP: ``vla_http`` on the port of :data:`VLA_TEACHER_PORTS`."""
    return {task: {"kind": "vla_http", "url": f"http://127.0.0.1:{port}"} for task, port in VLA_TEACHER_PORTS.items()}


def _cpu_vla_preset() -> Preset:
    """The VLA baseline: the CPU preset with each task's TinyVLA teacher over HTTP (:func:`_vla_teachers`; no
    fallback teacher), 100 demonstration episodes, the seven-task budgets."""
    budgets = {task: SEVEN_TASK_TIMESTEPS[task] for task in VLA_TEACHER_PORTS}
    return _cpu_with_task_teachers(_vla_teachers(), 3000, task_timesteps=budgets)


def _reference_vla_preset() -> Preset:
    """The VLA baseline at the reference budget: the ``reference`` preset (5 envs, 10,000 updates, an evaluation
    every 500, a final one over 100 episodes, 100 demonstration episodes, checkpoints) with each task's TinyVLA
    teacher over HTTP (:func:`_vla_teachers`) instead of the learned teachers."""
    return dataclasses.replace(_reference_preset(), teachers=_vla_teachers())


PRESETS = {
    "paper": _paper_preset,
    "cpu": _cpu_preset,
    "cpu_lightweight": _cpu_lightweight_preset,
    "cpu_lightweight_world_bias": _cpu_lightweight_world_bias_preset,
    "cpu_world_bias": functools.partial(_teacher_bias_preset, "world"),
    "cpu_orientation_bias": functools.partial(_teacher_bias_preset, "orientation"),
    "reference": _reference_preset,
    "cpu_vla": _cpu_vla_preset,
    "reference_vla": _reference_vla_preset,
}


def get_preset(name: str) -> Preset:
    """The preset called ``name`` (``"cpu"`` or ``"paper"``)."""
    if name not in PRESETS:
        raise ValueError(f"Unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    return PRESETS[name]()


def get_configuration(name: str) -> Configuration:
    if name not in CONFIGURATIONS:
        raise ValueError(f"Unknown configuration {name!r}; expected one of {sorted(CONFIGURATIONS)}")
    return CONFIGURATIONS[name]


def get_experiment(name: str) -> tuple[str, ...]:
    if name not in EXPERIMENTS:
        raise ValueError(f"Unknown experiment {name!r}; expected one of {sorted(EXPERIMENTS)}")
    return EXPERIMENTS[name]
