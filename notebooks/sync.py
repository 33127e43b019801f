"""Write each notebook ``notebooks/NN_name.ipynb`` from its paired percent-format script ``NN_name.py``
(jupytext's "percent" format: ``# %%`` starts a code cell, ``# %% [markdown]`` a Markdown cell whose
lines start with ``# ``). Outputs are left empty (stripped in git); CI executes the notebooks.

    python3 notebooks/sync.py            # rewrite every .ipynb from its .py
    python3 notebooks/sync.py --check    # exit 1 if any .ipynb differs from its .py
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def cells(text: str) -> list[dict]:
    out = []
    for chunk in re.split(r"^# %%", text, flags=re.M)[1:]:
        header, _, body = chunk.partition("\n")
        body = body.strip("\n")
        if "[markdown]" in header:
            source = "\n".join(line[2:] if line.startswith("# ") else line.lstrip("#") for line in body.splitlines())
            out.append({"cell_type": "markdown", "metadata": {}, "source": source.splitlines(keepends=True)})
        else:
            out.append({"cell_type": "code", "execution_count": None, "metadata": {}, "outputs": [],
                        "source": body.splitlines(keepends=True)})
    return out


def notebook(script: Path) -> str:
    numbered = [dict(cell, id=f"{script.stem[:2]}-{i:02d}") for i, cell in enumerate(cells(script.read_text()))]
    data = {"cells": numbered,
            "metadata": {"kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
                         "language_info": {"name": "python"},
                         "jupytext": {"formats": "ipynb,py:percent"}},
            "nbformat": 4, "nbformat_minor": 5}
    return json.dumps(data, indent=1) + "\n"


def main(argv) -> int:
    stale = []
    for script in sorted(HERE.glob("[0-9][0-9]_*.py")):
        target, text = script.with_suffix(".ipynb"), notebook(script)
        if "--check" in argv:
            if not target.is_file() or target.read_text() != text:
                stale.append(target.name)
        else:
            target.write_text(text)
    if stale:
        print("out of date (run python3 notebooks/sync.py):", ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
