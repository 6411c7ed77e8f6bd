"""The fast recipe study's base row on one arm task, on the local executor and on a local Ray instance
(its job in a Ray worker process), as one JSON object {executor: rows} on stdout. Run in the background
from the session's start (tests/conftest.py, `ray_comparison`): Ray's start-up is mostly waiting, and the
other tests go on meanwhile; tests/test_studies.py compares the two."""
import dataclasses
import json
import sys
from pathlib import Path

from fdp_lite.envs import suite
from fdp_lite.studies import recipe


def main(out_dir):
    recipe.get_suite = lambda name: dataclasses.replace(suite(name), tasks={"reach": "pretrain"})
    recipe.STUDIES["arm"] = {**recipe.ARM, "rows": {"base": {}}, "eval_only": {}}
    rows = {ex: recipe.reproduce("fast", Path(out_dir) / ex / "r.json", executor=ex, progress=False)["rows"]
            for ex in ("local", "ray")}
    print(json.dumps(rows))


if __name__ == "__main__":
    main(sys.argv[1])
