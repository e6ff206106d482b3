"""docs/tutorial.ipynb: committed without outputs, and it runs top to bottom.

The executing test starts a Jupyter kernel (``python3``, through ``nbclient`` and
``ipykernel``) in this interpreter's environment and fails on the first cell that raises.
Both need the notebook extra: ``pip install -e '.[notebook]'``; without it they skip.
"""

import sys
import time
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parent.parent / "docs" / "tutorial.ipynb"
INSTALL = "pip install -e '.[notebook]'"
TIMEOUT_S = 600          # per cell; the whole notebook takes a few minutes on 2 cores, cold
KERNEL = "python3"


def _read():
    nbformat = pytest.importorskip("nbformat", reason=f"nbformat is not installed: {INSTALL}")
    return nbformat, nbformat.read(NOTEBOOK, as_version=4)


def test_notebook_is_clean():
    """Valid nbformat 4, stored without outputs or execution counts."""
    nbformat, nb = _read()
    nbformat.validate(nb)
    assert nb.nbformat == 4
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "the tutorial has no code cells"
    dirty = [k for k, c in enumerate(nb.cells) if c.cell_type == "code"
             and (c.get("outputs") or c.get("execution_count") is not None)]
    assert not dirty, (f"cells {dirty} of {NOTEBOOK.name} hold outputs or execution counts: "
                       "clear them before committing")


def _probe_cell(nbformat):
    """A first cell that fails unless the kernel runs in this interpreter's environment."""
    return nbformat.v4.new_code_cell(
        "import sys\n"
        f"assert sys.prefix == {sys.prefix!r}, "
        "f'the kernel runs in {sys.prefix}, not in the environment of the tests'"
    )


def execute(path, workdir, timeout=TIMEOUT_S):
    """Run the notebook at ``path`` in a fresh ``python3`` kernel of this environment, with
    ``workdir`` as its working directory; returns the executed notebook.  Raises
    ``nbclient.exceptions.CellExecutionError`` (naming the cell and its traceback) when a
    cell fails, and ``AssertionError`` when the kernel is not this environment's."""
    nbformat = pytest.importorskip("nbformat", reason=f"nbformat is not installed: {INSTALL}")
    nbclient = pytest.importorskip("nbclient", reason=f"nbclient is not installed: {INSTALL}")
    pytest.importorskip("ipykernel", reason=f"ipykernel is not installed: {INSTALL}")
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(0, _probe_cell(nbformat))
    client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name=KERNEL,
                                     resources={"metadata": {"path": str(workdir)}})
    client.execute()
    return nb


def _outputs(nb, mime):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if mime in o.get("data", {})]


@pytest.mark.slow
def test_notebook_runs(tmp_path, monkeypatch):
    """Every cell runs; the pictures, the plot and the video are shown inline; every file the
    notebook writes lands in its own temporary folder (under the test's ``TMPDIR``)."""
    monkeypatch.setenv("TMPDIR", str(tmp_path))   # the kernel inherits it: tempfile.mkdtemp
    start = time.perf_counter()
    nb = execute(NOTEBOOK, tmp_path)
    seconds = time.perf_counter() - start
    print(f"{NOTEBOOK.name} ran in {seconds:.0f} s")
    images = len(_outputs(nb, "image/png"))
    assert images >= 4, f"{images} pictures shown inline, not 4 (snapshot, kymograph, plot, profiles)"
    videos = sum("<video" in "".join(o["data"]["text/html"]) for o in _outputs(nb, "text/html"))
    assert videos == 1, f"{videos} embedded videos, not the demo's 1"
    work = [p for p in tmp_path.iterdir() if p.name.startswith("activegran-tutorial-")]
    assert len(work) == 1, f"the notebook's folder under {tmp_path}: {work}"
    names = {p.name for p in work[0].iterdir()}
    assert {"passive.h5", "active.h5", "demo.mp4", "profiles.png"} <= names, names
    assert not [p for p in tmp_path.iterdir() if p not in work], "files written outside its folder"


def test_execute_fails_on_a_failing_cell(tmp_path):
    """The helper of the test above stops at a cell that raises and names its error."""
    nbformat = pytest.importorskip("nbformat", reason=f"nbformat is not installed: {INSTALL}")
    nbclient = pytest.importorskip("nbclient", reason=f"nbclient is not installed: {INSTALL}")
    v4 = nbformat.v4
    nb = v4.new_notebook(cells=[v4.new_code_cell("x = 1"),
                                v4.new_code_cell("raise RuntimeError('broken on purpose')"),
                                v4.new_code_cell("x = 2")])
    path = tmp_path / "broken.ipynb"
    nbformat.write(nb, path)
    with pytest.raises(nbclient.exceptions.CellExecutionError, match="broken on purpose"):
        execute(path, tmp_path, timeout=60)
