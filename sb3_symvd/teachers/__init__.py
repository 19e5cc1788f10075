"""Teachers: anything that labels states with actions (planners, learned policies, VLAs)."""

from sb3_symvd.teachers.base import ActionTransformTeacher, PlannerTeacher, Teacher
from sb3_symvd.teachers.evaluation import evaluate_teacher, make_seeded_vec_env
from sb3_symvd.teachers.imperfect import ImperfectTeacher, calibrate
from sb3_symvd.teachers.policy import PolicyTeacher
from sb3_symvd.teachers.registry import TEACHER_KINDS, check_teacher_spec, make_teacher, parse_teacher_spec
from sb3_symvd.teachers.symmetry_breaking import (
    MaskedTeacher,
    OrbitAveragedTeacher,
    orbit_actions,
    symmetry_breaking,
    teacher_states,
)
from sb3_symvd.teachers.tiny_vla import TinyVLA
from sb3_symvd.teachers.vla import ActServer, OpenVLAInProcess, VLAClient, VLATeacher
from sb3_symvd.teachers.vla_mapping import VLAActionMapping
from sb3_symvd.teachers.world_bias import WorldBiasTeacher

__all__ = [
    "TEACHER_KINDS",
    "ActionTransformTeacher",
    "ActServer",
    "ImperfectTeacher",
    "MaskedTeacher",
    "OpenVLAInProcess",
    "OrbitAveragedTeacher",
    "PlannerTeacher",
    "PolicyTeacher",
    "Teacher",
    "TinyVLA",
    "VLAActionMapping",
    "VLAClient",
    "VLATeacher",
    "WorldBiasTeacher",
    "calibrate",
    "evaluate_teacher",
    "make_seeded_vec_env",
    "make_teacher",
    "orbit_actions",
    "check_teacher_spec",
    "parse_teacher_spec",
    "symmetry_breaking",
    "teacher_states",
]
