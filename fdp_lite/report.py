"""Numbers a notebook reports: a headline for the course summary, and a closing table.

`python -m fdp_lite course` sets FDP_NOTEBOOK to the notebook's name before executing it, and
reads back the headline written here for its summary table.
"""
import json
import os

from .paths import build_dir


def headline(label, value, fmt="{:.3g}"):
    """Record this notebook's headline number (e.g. 'energy distance, DDPM' = 0.012)."""
    notebook = os.environ.get("FDP_NOTEBOOK", "interactive")
    text = fmt.format(value) if isinstance(value, (int, float)) else str(value)
    record = {"label": label, "value": value if isinstance(value, (int, float, str)) else text, "text": text}
    (build_dir("headlines") / f"{notebook}.json").write_text(json.dumps(record))
    return record


def table(rows, title=None):
    """Print rows (a list of dicts with the same keys) as an aligned text table; return the text."""
    if not rows:
        return ""
    keys = list(rows[0])
    cells = [[_fmt(r.get(k)) for k in keys] for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    line = lambda vals: "  ".join(v.ljust(w) for v, w in zip(vals, widths))
    out = ([title] if title else []) + [line(keys), line(["-" * w for w in widths])] + [line(c) for c in cells]
    text = "\n".join(out)
    print(text)
    return text


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)
