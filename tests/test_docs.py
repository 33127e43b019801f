"""docs/equations.md names only functions that exist and links only files (and symbols) that exist;
every python snippet of docs/extending.md runs as written."""

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
EQUATIONS = (DOCS / "equations.md").read_text()


def resolve(dotted: str):
    """Import the longest importable module prefix of ``dotted`` and getattr the rest."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            value = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for name in parts[cut:]:
            value = getattr(value, name)  # AttributeError: the doc names a missing function
        return value
    raise ModuleNotFoundError(dotted)


def test_every_named_function_exists():
    names = sorted(set(re.findall(r"`(vjax(?:\.\w+)+)`", EQUATIONS)))
    assert len(names) > 20
    for name in names:
        assert callable(resolve(name)), name


def test_every_link_points_at_a_file_and_symbol():
    links = re.findall(r"\]\(([^)#\s]+)(?:#(\w+))?\)", EQUATIONS)
    assert len(links) > 20
    for target, symbol in links:
        path = (DOCS / target).resolve()
        assert path.is_file(), target
        if symbol:
            source = path.read_text()
            assert re.search(rf"^\s*(?:def|class)\s+{symbol}\b|^{symbol}\s*=", source, re.M), f"{target}#{symbol}"


def test_the_link_and_the_name_agree():
    """In each cell `vjax.a.b.f` ([vjax/a/b.py](../vjax/a/b.py#f)): the file and symbol are the name's."""
    pairs = re.findall(r"`(vjax(?:\.\w+)+)` \(\[[^\]]+\]\(\.\./([^)#]+)#(\w+)\)\)", EQUATIONS)
    assert len(pairs) > 20
    for dotted, target, symbol in pairs:
        module, name = dotted.rsplit(".", 1)
        assert target == module.replace(".", "/") + ".py" and symbol == name, dotted


def test_every_numbered_equation_is_listed():
    """Each paper's numbered equations 1..N each have a row (a function or 'not implemented yet')."""
    counts = {"ICRA 2013": 5, "Chapter (Robot Learning for Persistent Autonomy)": 8, "IAUV 2014": 11,
              "Carrera 2012": 3}
    sections = re.split(r"^## ", EQUATIONS, flags=re.M)[1:]
    found = {s.splitlines()[0]: s for s in sections}
    for title, n in counts.items():
        rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| (\d+) \|(?:[^|\\]|\\.)*\| (.*) \|$", found[title], re.M)}
        assert sorted(rows, key=int) == [str(i) for i in range(1, n + 1)], title
        for eq, cell in rows.items():
            assert "`vjax." in cell or "not implemented yet" in cell, (title, eq)


def snippets(name: str):
    return re.findall(r"^```python\n(.*?)^```", (DOCS / name).read_text(), re.M | re.S)


def test_extending_snippets_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("VJAX_NO_COMPILATION_CACHE", "1")  # no cache set up from inside the test process
    blocks = snippets("extending.md")
    assert len(blocks) == 4
    namespace = {"__name__": "docs_extending"}
    for block in blocks:
        exec(compile(block, "docs/extending.md", "exec"), namespace)
    assert "CEM" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["equations.md", "extending.md"])
def test_linked_from_the_readme(name):
    assert f"docs/{name}" in (ROOT / "README.md").read_text()


def test_notebooks_match_their_scripts():
    """notebooks/NN_*.ipynb are generated from the paired NN_*.py (outputs stripped): none is stale."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("notebook_sync", ROOT / "notebooks" / "sync.py")
    sync = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sync)
    scripts = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
    assert len(scripts) >= 4
    assert sync.main(["--check"]) == 0
    for script in scripts:
        assert '"outputs": []' in script.with_suffix(".ipynb").read_text()
