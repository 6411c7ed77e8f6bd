"""The exercise machinery: every registered exercise's reference answer passes its check, a stub is
'not attempted' and the notebook goes on with the reference, a wrong answer is 'wrong' with its
hint, and `grade` reports a learner's notebook with the right exit code."""
import json
import math
from concurrent.futures import ThreadPoolExecutor

import nbformat
import numpy as np
import pytest

from fdp_lite.__main__ import main
from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import data as ex_data
from fdp_lite.exercises import fdp as ex_fdp
from fdp_lite.exercises import multitask as ex_multitask
from fdp_lite.exercises import poe as ex_poe
from fdp_lite.exercises._check import GRADE_FILE, REGISTRY, is_stub
from fdp_lite.exercises.solutions import data as solutions_data
from fdp_lite.exercises.solutions import multitask as solutions_multitask
from fdp_lite.grade import fill_solutions, grade

NOTEBOOKS = [f"{i:02d}" for i in range(9)]


def test_the_course_has_enough_exercises_in_every_notebook():
    per = {nb: [e.name for e in REGISTRY.values() if e.notebook == nb] for nb in NOTEBOOKS}
    assert all(per[nb] for nb in NOTEBOOKS), per
    assert sum(len(per[nb]) for nb in NOTEBOOKS[:7]) >= 16, per  # notebooks 00-06
    assert all(e.what for e in REGISTRY.values())


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_reference_answer_passes_its_check(name):
    check = REGISTRY[name]
    assert check(check.solution, strict=True) is check.solution


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_a_stub_is_not_attempted_and_the_notebook_goes_on_with_the_reference(name, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(GRADE_FILE, str(tmp_path / "grade.jsonl"))
    namespace = {}
    exec(f"def {name}(*args, **kwargs):\n    raise NotImplementedError", namespace)  # no source: the call path
    check = REGISTRY[name]
    assert check(namespace[name]) is check.solution
    assert f"[not attempted yet] exercise '{name}'" in capsys.readouterr().out
    rec = json.loads((tmp_path / "grade.jsonl").read_text())
    assert (rec["exercise"], rec["status"], rec["notebook"]) == (name, "not attempted", check.notebook)


def test_checking_references_grades_the_reference_too_and_keeps_the_random_streams(tmp_path, monkeypatch, capsys):
    """FDP_CHECK_REFERENCES=1: the check records the reference's result beside the answer's and prints
    nothing more; a reference that fails is recorded wrong, and what it drew from the global random
    streams is given back."""
    import torch

    from fdp_lite.exercises._check import CHECK_REFERENCES

    monkeypatch.setenv(GRADE_FILE, str(tmp_path / "grade.jsonl"))
    monkeypatch.setenv(CHECK_REFERENCES, "1")
    check = REGISTRY["compose_eps"]
    namespace = {}
    exec("def compose_eps(*args, **kwargs):\n    raise NotImplementedError", namespace)
    assert check(namespace["compose_eps"]) is check.solution
    assert capsys.readouterr().out.count("exercise 'compose_eps'") == 1

    def drawing(*args, **kwargs):  # a reference gone wrong, drawing from torch's and NumPy's global streams
        return torch.rand(()) + np.random.rand()

    monkeypatch.setattr(check, "solution", drawing)
    torch.manual_seed(5)
    np.random.seed(5)
    check(namespace["compose_eps"])
    after = torch.rand(()), np.random.rand()
    torch.manual_seed(5)
    np.random.seed(5)
    assert after == (torch.rand(()), np.random.rand())
    lines = [json.loads(line) for line in (tmp_path / "grade.jsonl").read_text().splitlines()]
    assert [(r["of"], r["status"]) for r in lines] == [("reference", "passed"), ("answer", "not attempted"),
                                                       ("reference", "wrong"), ("answer", "not attempted")]


def test_an_answer_the_check_cannot_use_is_wrong_not_a_crash(capsys):
    from fdp_lite.exercises import upcycling

    class Odd:  # neither a list nor comparable: the check's own code trips over it
        def __len__(self):
            raise TypeError("no length")

    upcycling.check_predict_most_hurt(lambda weights: Odd())
    assert "[wrong] exercise 'predict_most_hurt'" in capsys.readouterr().out


def test_is_stub_reads_the_source():
    def stub(x):
        """A docstring."""
        raise NotImplementedError  # YOUR CODE HERE

    def answer(x):
        raise NotImplementedError if x else ValueError

    assert is_stub(stub) and not is_stub(answer) and not is_stub(len)


def test_a_wrong_answer_is_reported_with_its_hint_and_replaced(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv(GRADE_FILE, str(tmp_path / "g.jsonl"))
    wald = lambda s, n, z=1.96: (max(0, s / n - z * math.sqrt(s / n * (1 - s / n) / n)),
                                 min(1, s / n + z * math.sqrt(s / n * (1 - s / n) / n)))
    assert ex_multitask.check_wilson_interval(wald) is solutions_multitask.wilson_interval
    out = capsys.readouterr().out
    assert "[wrong] exercise 'wilson_interval'" in out and "Wald" in out
    assert json.loads((tmp_path / "g.jsonl").read_text())["status"] == "wrong"


def _zero_one(x):
    lo, hi = x.min(0), x.max(0)
    r = np.where(hi > lo, hi - lo, 1.0)
    return 1 / r, -lo / r


def _no_constant_case(x):
    lo, hi = x.min(0), x.max(0)
    half = np.maximum((hi - lo) / 2, 1e-4)
    return 1 / half, -(lo + half) / half


def _standardise(x):
    return 1 / (x.std(0) + 1e-8), -x.mean(0) / (x.std(0) + 1e-8)


def _divide_by_zero(x):
    lo, hi = x.min(0), x.max(0)
    with np.errstate(all="ignore"):
        return 2 / (hi - lo), -(hi + lo) / (hi - lo)


def _threshold(on_full_range=False, strict=True):
    def scale_offset(x):
        lo, hi = x.min(0), x.max(0)
        half = (hi - lo) / 2
        spread = hi - lo if on_full_range else half
        changing = spread > 1e-4 if strict else spread >= 1e-4
        scale = np.where(changing, 1 / np.maximum(half, 1e-4), 1.0)
        return scale, -(lo + half) * scale
    return scale_offset


def _one_over_range(x):
    lo, hi = x.min(0), x.max(0)
    scale = np.where((hi - lo) / 2 > 1e-4, 1 / np.maximum(hi - lo, 1e-4), 1.0)
    return scale, -(lo + (hi - lo) / 2) * scale


@pytest.mark.parametrize("wrong, hint", [(_zero_one, r"\[0, 1\]"), (_no_constant_case, "constant one"),
                                         (_standardise, "standardises"), (_divide_by_zero, "never changes"),
                                         (_threshold(on_full_range=True), "not on max - min"),
                                         (_threshold(strict=False), "strict"), (_one_over_range, r"\[-0.5, 0.5\]")])
def test_minmax_scale_offset_rejects_typical_mistakes(wrong, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex_data.check_minmax_scale_offset.strict_check(wrong)


def test_minmax_scale_offset_reference_on_a_small_case():
    scale, offset = solutions_data.minmax_scale_offset(np.array([[0.0, 5.0], [2.0, 5.0]]))
    np.testing.assert_allclose(np.array([[0.0, 5.0], [2.0, 5.0]]) * scale + offset, [[-1, 0], [1, 0]])


def _no_denominator(s, n, z=1.96):
    p = s / n
    c, h = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, c - h), min(1.0, c + h)


@pytest.mark.parametrize("wrong, hint", [
    (lambda s, n, z=1.96: (max(0, s / n - z * math.sqrt(s / n * (1 - s / n) / n)),
                           min(1, s / n + z * math.sqrt(s / n * (1 - s / n) / n))), "Wald"),
    (_no_denominator, r"1 \+ z²/n"),
    (lambda s, n, z=1.96: (s / n, s / n), "centre"),
    (lambda s, n, z=1.96: 1 / 0, "raised ZeroDivisionError"),
    (lambda s, n, z=1.96: solutions_multitask.wilson_interval(s, n), "use the z argument"),  # z hard-coded
])
def test_wilson_interval_rejects_typical_mistakes(wrong, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex_multitask.check_wilson_interval.strict_check(wrong)


# -- grade on small notebooks numbered 00 (its one exercise: contact_time) ----------------------------
def _notebook(path, sources, exercise_cell=None):
    cells = [nbformat.v4.new_code_cell(s) for s in sources]
    if exercise_cell is not None:
        cells[exercise_cell].metadata["tags"] = ["exercise"]
    nbformat.write(nbformat.v4.new_notebook(cells=cells), path)
    return path


def test_grade_reports_wrong_with_its_hint_and_a_deleted_check_as_not_run(tmp_path, capsys):
    wrong = _notebook(tmp_path / "00_wrong.ipynb", [
        "import numpy as np\nfrom fdp_lite.exercises import tools as ex",
        "def contact_time(h0, radius, g):\n    return np.sqrt(2 * h0 / g)",
        "contact_time = ex.check_contact_time(contact_time)\nprint(contact_time(1.0, 0.1, 9.81))"], 1)
    deleted = _notebook(tmp_path / "00_deleted.ipynb", ["x = 1"])
    with ThreadPoolExecutor(1) as pool:  # the two kernels side by side (grade itself prints nothing)
        not_run = pool.submit(grade, deleted)
        assert main(["grade", str(wrong), "--json"]) == 1
        assert not_run.result()["exercises"][0]["status"] == "not run"
    result = json.loads(capsys.readouterr().out)
    (row,) = result["exercises"]
    assert row["status"] == "wrong" and "lowest point" in row["message"] and result["status"] == "ok"


def test_grade_rejects_a_file_that_is_not_a_course_notebook(tmp_path):
    with pytest.raises(SystemExit):
        main(["grade", str(tmp_path / "missing.ipynb")])
    _notebook(tmp_path / "notes.ipynb", ["x = 1"])
    with pytest.raises(ValueError, match="expected a course notebook named NN_"):
        grade(tmp_path / "notes.ipynb")


def test_fill_solutions_pastes_the_reference_source():
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("def wilson_interval(s, n, z=1.96):\n"
                                                                   "    raise NotImplementedError")])
    nb.cells[0].metadata["tags"] = ["exercise"]
    fill_solutions(nb)
    assert "import math" in nb.cells[0].source and "denom = 1 + z * z / n" in nb.cells[0].source
    nb.cells[0].source = "def not_an_exercise():\n    pass"
    with pytest.raises(ValueError, match="expected names of registered exercises"):
        fill_solutions(nb)


def test_grade_list_names_every_exercise(capsys):
    assert main(["grade", "--list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["exercise"] for r in rows} == set(REGISTRY)


# -- more typical mistakes for the exercises whose own test files name only two -----------------------
def test_window_episode_names_a_start_padding_mistake():
    from fdp_lite.exercises import data as ex
    from fdp_lite.exercises.solutions import data

    def no_start_padding(obs, action, To, H, Ta):  # starts at 0: the first To-1 windows are missing
        o, a = data.window_episode(obs, action, To, H, Ta)
        return o[To - 1:], a[To - 1:]

    def shifted(obs, action, To, H, Ta):  # the right count, but every window one step late
        o, a = data.window_episode(np.concatenate([obs[1:], obs[-1:]]), np.concatenate([action[1:], action[-1:]]),
                                   To, H, Ta)
        return o, a

    with pytest.raises(ExerciseError, match="one per start"):
        ex.check_window_episode.strict_check(no_start_padding)
    with pytest.raises(ExerciseError, match="windows differ"):
        ex.check_window_episode.strict_check(shifted)


def test_predict_most_hurt_names_the_transposed_question():
    from fdp_lite.exercises import upcycling as ex

    most_used = lambda w: [f"component {int(np.argmax(v))}" for v in w.values()]  # each task's favourite
    with pytest.raises(ExerciseError, match="other way round|expected a list of"):
        ex.check_predict_most_hurt.strict_check(most_used)


# ------------------------------------------------------------------ stubs: not attempted, the notebook goes on
@pytest.mark.parametrize("check, stub_source", [
    (ex_poe.check_ula_step, "def ula_step(x, eps_fn, t, schedule, eta, z):\n    raise NotImplementedError\n"),
    (ex_fdp.check_masked_compose,
     "def masked_compose(component_eps, logits, mask):\n    raise NotImplementedError  # YOUR CODE HERE\n"),
    (ex_fdp.check_fdp_loss,
     'def fdp_loss(policy, obs, action, noise, t):\n    """doc"""\n    raise NotImplementedError\n'),
])
def test_a_stub_is_not_attempted_and_the_reference_goes_on(check, stub_source, tmp_path, monkeypatch, capsys):
    path = tmp_path / "stub.py"
    path.write_text(stub_source)
    namespace = {}
    exec(compile(stub_source, str(path), "exec"), namespace)   # inspect.getsource needs a file
    monkeypatch.setenv("FDP_GRADE_FILE", str(tmp_path / "grade.jsonl"))
    stub = next(v for k, v in namespace.items() if callable(v) and not k.startswith("__"))
    assert check(stub) is check.solution
    out = capsys.readouterr().out
    assert f"[not attempted yet] exercise '{check.name}'" in out
    assert '"status": "not attempted"' in (tmp_path / "grade.jsonl").read_text()



def test_the_2d_exercises_are_registered_with_their_notebooks():
    from fdp_lite.exercises._check import for_notebook
    assert [e.name for e in for_notebook("02")] == ["product_of_gaussians", "composed_eps", "ula_step"]
    assert [e.name for e in for_notebook("03")] == ["compose_eps", "affine_weights", "masked_compose", "fdp_loss"]


def test_a_prediction_is_set_beside_the_measured_outcome(capsys):
    from fdp_lite.exercises import predict

    choices = ("better", "worse", "about the same")
    assert predict.reveal("q", "worse", choices, "worse", because="gap +0.1")
    assert "[as predicted] q: you predicted 'worse'; this run says 'worse' (gap +0.1)." in capsys.readouterr().out
    assert not predict.reveal("q", "better", choices, "worse") and "[not as predicted]" in capsys.readouterr().out
    assert not predict.reveal("q", None, choices, "worse") and "no prediction written down" in capsys.readouterr().out
    with pytest.raises(ValueError, match=r"prediction: got 'faster', expected None or one of"):
        predict.reveal("q", "faster", choices, "worse")
    with pytest.raises(ValueError, match=r"outcome: got 'odd', expected one of"):
        predict.reveal("q", None, choices, "odd")
