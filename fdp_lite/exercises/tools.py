"""Checks for notebook 00 (tools tour): the install, and a ball's first contact with the floor."""
import math
from importlib import metadata

import numpy as np

from ._check import ExerciseError, exercise, expect, passed
from .solutions import tools as solutions

G = 9.81  # m/s^2, MuJoCo's default gravity is (0, 0, -9.81)

# Versions the course was built and tested with (other versions may work; they are reported).
TESTED = {
    "torch": "2.13",
    "mujoco": "3.3.0",
    "dm-control": "1.0.28",
    "meshcat": "0.3.2",
    "rerun-sdk": "0.41.0",
    "numpy": None,
    "opencv-python-headless": None,
}


def installed_versions(packages=None):
    """Distribution name -> installed version (None when it is not installed)."""
    out = {}
    for name in packages or TESTED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def check_install(required=("torch", "mujoco", "dm-control", "meshcat", "rerun-sdk", "numpy")):
    """Each required package is installed and imports; returns rows for a table.

    A version other than the tested one is reported (column `note`), not an error.
    """
    modules = {"dm-control": "dm_control", "rerun-sdk": "rerun", "opencv-python-headless": "cv2"}
    versions = installed_versions()
    rows = []
    for name, version in versions.items():
        tested = TESTED.get(name)
        note = ""
        if version is None:
            expect(name not in required, "install", f"{name} is not installed (expected version {tested or 'any'})")
            note = "not installed (optional)"
        else:
            try:
                __import__(modules.get(name, name))
            except Exception as exc:  # an installed package that does not import is broken
                raise ExerciseError(f"exercise 'install': {name} {version} is installed "
                                    f"but does not import: {exc}") from exc
            if tested and not version.startswith(tested):
                note = f"tested with {tested}"
        rows.append({"package": name, "version": version or "-", "note": note})
    print(f"[ok] install: {sum(v is not None for v in versions.values())} packages import")
    return rows


@exercise('00', solutions.contact_time,
          "two dozen fixed and random (h0, radius, g), the Moon's gravity and a ball starting on the floor included")
def check_contact_time(fn, n_random=20, seed=0):
    """fn(h0, radius, g) -> seconds to first contact; compared with the reference on fixed and
    random cases, to a relative 1e-6."""
    name = "contact_time"
    rng = np.random.default_rng(seed)
    cases = [(1.0, 0.05, G), (0.5, 0.1, G), (2.0, 0.2, 1.62), (0.3, 0.3, G)]
    cases += [(float(r + rng.uniform(0, 3)), float(r), float(rng.uniform(1, 25)))
              for r in rng.uniform(0.01, 0.5, size=n_random)]
    for h0, r, g in cases:
        want = solutions.contact_time(h0, r, g)
        try:
            got = fn(h0, r, g)
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc} "
                                f"for h0={h0}, radius={r}, g={g}") from exc
        try:
            got = float(got)
        except (TypeError, ValueError):
            raise ExerciseError(f"exercise '{name}': for h0={h0}, radius={r}, g={g} it returned "
                                f"{got!r}, expected a number of seconds") from None
        expect(math.isfinite(got), name, f"for h0={h0}, radius={r}, g={g} it returned {got}, expected a finite number")
        hint = ""
        if abs(got - math.sqrt(2 * h0 / g)) < 1e-9 and r > 0:
            hint = " Hint: the ball touches when its lowest point, not its centre, reaches the floor."
        elif min(abs(got - math.sqrt((h0 - r) / g)), abs(got - 2 * (h0 - r) / g)) < 1e-9:
            hint = " Hint: from h = (1/2) g t^2, solve for t."
        expect(abs(got - want) <= 1e-6 * max(1.0, want), name,
               f"for h0={h0}, radius={r}, g={g} it returned {got:.6g} s, expected {want:.6g} s.{hint}")
    return passed(f"{len(cases)} cases agree with the reference")


def check_against_mujoco(t_formula, t_mujoco, dt):
    """The formula's contact time and the one read off a MuJoCo rollout with timestep dt agree
    to within two timesteps (MuJoCo only looks at whole steps)."""
    name = "contact_time vs MuJoCo"
    t_formula, t_mujoco, dt = float(t_formula), float(t_mujoco), float(dt)
    expect(math.isfinite(t_mujoco), name, f"t_mujoco: got {t_mujoco}, expected the time of first contact "
                                           "(did the ball reach the floor within the rollout?)")
    gap = abs(t_formula - t_mujoco)
    expect(gap <= 2 * dt + 1e-9, name,
           f"formula says {t_formula:.4f} s, MuJoCo {t_mujoco:.4f} s: {gap:.4f} s apart, expected within "
           f"2 timesteps ({2 * dt:.4f} s)")
    print(f"[ok] {name}: {t_formula:.4f} s vs {t_mujoco:.4f} s, {gap / dt:.2f} timesteps apart")
    return True
