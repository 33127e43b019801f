"""Every data file the library loads ships with it: a non-editable install (a wheel) holds only what
pyproject's package-data names besides the Python modules."""

import fnmatch
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_data_file_under_vjax_is_named_in_package_data():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = config["tool"]["setuptools"]["package-data"]
    data = [p for p in (ROOT / "vjax").rglob("*") if p.is_file() and p.suffix not in (".py", ".pyc")
            and "__pycache__" not in p.parts]
    assert data, "expected the mission's .npz files under vjax/"
    missing = []
    for path in data:
        package = ".".join(path.parent.relative_to(ROOT).parts)
        if not any(fnmatch.fnmatch(path.name, pat) for pat in patterns.get(package, [])):
            missing.append(str(path.relative_to(ROOT)))
    assert missing == [], f"data files a wheel would leave out (add them to [tool.setuptools.package-data]): {missing}"
