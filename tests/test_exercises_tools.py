"""Notebook 00's exercise checks (fdp_lite.exercises.tools): contact_time accepts the reference and
rejects a wrong answer with its hint; the MuJoCo comparison and the install check."""
import numpy as np
import pytest

from fdp_lite.exercises import tools as ex
from fdp_lite.exercises._check import ExerciseError
from fdp_lite.exercises.solutions import tools as solutions_tools


def test_contact_time_check_accepts_the_reference():
    assert ex.check_contact_time.strict_check(solutions_tools.contact_time)


def test_contact_time_check_rejects_a_wrong_answer_with_a_hint():
    with pytest.raises(ExerciseError, match="lowest point"):
        ex.check_contact_time.strict_check(lambda h0, r, g: np.sqrt(2 * h0 / g))  # forgot the radius
    with pytest.raises(ExerciseError, match="raised ZeroDivisionError"):
        ex.check_contact_time.strict_check(lambda h0, r, g: 1 / 0)
    with pytest.raises(ExerciseError, match="expected a number"):
        ex.check_contact_time.strict_check(lambda h0, r, g: "soon")


def test_check_against_mujoco():
    assert ex.check_against_mujoco(0.4401, 0.4400, 0.002) is True
    with pytest.raises(ExerciseError, match="within 2 timesteps"):
        ex.check_against_mujoco(0.44, 0.50, 0.002)


def test_check_install_reports_rows():
    rows = ex.check_install()
    assert {r["package"] for r in rows} >= {"torch", "mujoco", "meshcat", "rerun-sdk"}


