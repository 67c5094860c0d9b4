"""Every notebook, converted from its jupytext source and executed headless (NRS_FAST=1).

Each notebook runs twice: the full version and the student version (solution cells removed and
skipped). A notebook with a failing cell fails its test; ``test_harness_fails_on_broken_notebook``
proves it on a notebook written here. A notebook that leaves files in its temporary folder fails
too (training runs write checkpoints of ~200 MB each).
"""

import os

import pytest

from nrs_lite import notebook_tools

NOTEBOOKS = notebook_tools.notebook_sources()
TIMEOUT = int(os.environ.get("NRS_NOTEBOOK_TIMEOUT", "600"))


def test_there_are_notebooks():
    assert any(p.stem.startswith("00_") for p in NOTEBOOKS), notebook_tools.NOTEBOOK_DIR


@pytest.mark.parametrize("version", ["full", "student"])
@pytest.mark.parametrize("source", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook(source, version, tmp_path, monkeypatch):
    monkeypatch.setenv("NRS_FAST", "1")
    scratch = tmp_path / "tmp"  # the kernel's temporary folder: it must be empty again when the kernel exits
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    nb = notebook_tools.to_ipynb(source, tmp_path, student=version == "student")
    error = notebook_tools.execute(nb, timeout=TIMEOUT)
    if error:
        pytest.fail(error, pytrace=False)
    # torch makes its (shared, reused) compile-cache folder torchinductor_<user> there on import
    left = sorted(p.name for p in scratch.iterdir() if not p.name.startswith("torchinductor_"))
    assert not left, f"{source.name}: temporary files left behind after the kernel exited: {left}"


BROKEN = """# %% [markdown]
# A notebook whose second code cell fails.

# %%
x = 1

# %%
raise RuntimeError("this cell is broken on purpose")

# %%
y = 2
"""


def test_harness_fails_on_broken_notebook(tmp_path):
    source = tmp_path / "99_broken.py"
    source.write_text(BROKEN)
    nb = notebook_tools.to_ipynb(source, tmp_path / "out")
    error = notebook_tools.execute(nb, timeout=60)
    assert error is not None and "this cell is broken on purpose" in error
    assert "cell 2" in error


def test_harness_passes_on_good_notebook(tmp_path):
    source = tmp_path / "98_good.py"
    source.write_text(BROKEN.replace('raise RuntimeError("this cell is broken on purpose")', "z = x + 1"))
    nb = notebook_tools.to_ipynb(source, tmp_path / "out")
    assert notebook_tools.execute(nb, timeout=60) is None


def test_student_version_has_no_solution_code(tmp_path):
    import nbformat

    for source in NOTEBOOKS:
        full = nbformat.read(notebook_tools.to_ipynb(source, tmp_path / "full"), 4)
        student = nbformat.read(notebook_tools.to_ipynb(source, tmp_path / "student", student=True), 4)
        solutions = [c.source for c in full.cells if notebook_tools.SOLUTION_TAG in c.metadata.get("tags", [])]
        assert solutions, f"{source.name}: no cell tagged 'solution' (every notebook ends with exercises)"
        text = "\n".join(c.source for c in student.cells)
        for sol in solutions:
            assert sol.strip() not in text, f"{source.name}: solution code left in the student version"
        assert not any(notebook_tools.SOLUTION_TAG in c.metadata.get("tags", []) for c in student.cells)
