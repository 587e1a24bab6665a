"""Fixtures of the study tests (tests/study/study_fixtures.py)."""

from study_fixtures import study_dir  # noqa: F401
