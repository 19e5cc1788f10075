"""Teachers: anything that labels states with actions (planners, learned policies, VLAs)."""

from sb3_symvd.teachers.base import PlannerTeacher, Teacher

__all__ = ["PlannerTeacher", "Teacher"]
