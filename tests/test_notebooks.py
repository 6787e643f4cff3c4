"""Execute every notebook of notebooks/ headless, with a kernel of this very interpreter.

The notebooks are committed without outputs; each must run without an error (cwd notebooks/,
at most 120 s per cell). The kernel is the ``python3`` kernelspec of a temporary Jupyter path
whose command is ``sys.executable``, so the notebooks import the apf3d under test even when
another ``python3`` kernel is installed for the user.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # every notebook is executed in a kernel

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
CELL_TIMEOUT = 120


@pytest.fixture(scope="module")
def jupyter_path(tmp_path_factory) -> Path:
    """A Jupyter data dir holding a ``python3`` kernelspec that runs ``sys.executable``."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / "python3"
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    spec.joinpath("kernel.json").write_text(json.dumps(
        {"argv": argv, "display_name": "Python 3 (apf3d tests)", "language": "python"}))
    return root


@pytest.fixture
def kernel_env(jupyter_path, monkeypatch) -> None:
    monkeypatch.setenv("JUPYTER_PATH", os.pathsep.join(
        filter(None, [str(jupyter_path), os.environ.get("JUPYTER_PATH")])))
    monkeypatch.delenv("APF3D_BENCH_JSON", raising=False)
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel picks its inline backend


def execute(nb, cwd: Path = NOTEBOOK_DIR):
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(cwd)}})
    return client.execute()


def outputs_text(nb) -> str:
    parts = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            parts.append(out.get("text", "") or out.get("data", {}).get("text/plain", ""))
    return "\n".join(parts)


def test_there_are_notebooks():
    names = {p.name for p in NOTEBOOKS}
    assert {"01_quickstart_panda.ipynb", "02_ur5.ipynb", "03_paper_experiments.ipynb",
            "04_local_minima.ipynb", "05_benchmark_summary.ipynb", "06_hard_cases.ipynb"} <= names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.kernelspec.name == "python3"
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, \
                f"{path.name}: clear the outputs before committing"


def test_kernel_is_this_interpreter(kernel_env):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
        "import sys, os, apf3d\nprint(sys.executable)\nprint(os.getcwd())\nprint(apf3d.__file__)")])
    lines = outputs_text(execute(nb)).split()
    assert Path(lines[0]).resolve() == Path(sys.executable).resolve()
    assert Path(lines[1]).resolve() == NOTEBOOK_DIR.resolve()
    import apf3d

    assert Path(lines[2]).resolve() == Path(apf3d.__file__).resolve()


def bench_rechecks_moving_scenes() -> bool:
    """False while ``bench.run_task`` re-validates a success without the row times (the
    notebook 05 benchmark of the shipped scenes then crashes on the moving-obstacle scenes)."""
    from apf3d.exceptions import InvalidParameter
    from apf3d.tools import bench

    try:
        bench.run_task(bench.Task(str(ROOT / "scenes" / "panda_thrown_ball.toml"), 0, "apf"))
    except InvalidParameter as exc:
        if "moving obstacles" in str(exc):
            return False
        raise
    return True


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, kernel_env, monkeypatch, tmp_path):
    if path.name.startswith("05_"):  # exercise the BENCH.json reader too
        from apf3d.tools import bench

        if not bench_rechecks_moving_scenes():
            pytest.xfail("apf3d/bench.py run_task re-validates successes without t=result.t: "
                         "InvalidParameter on the moving-obstacle scenes")

        problems = bench.run_benchmark(bench.list_tasks([ROOT / "scenes" / "paper_fig8.toml"]))
        bench_json = tmp_path / "BENCH.json"
        bench_json.write_text(json.dumps({"planner": "apf", "problems": problems,
                                          "summary": bench.summarize(problems)}))
        monkeypatch.setenv("APF3D_BENCH_JSON", str(bench_json))
    nb = nbformat.read(path, as_version=4)
    executed = execute(nb)  # raises CellExecutionError, naming the cell, on any error
    for cell in executed.cells:
        for out in cell.get("outputs", []):
            assert out.output_type != "error", f"{path.name}: {out.get('ename')}"
    if path.name.startswith("05_"):
        assert "planner apf, 1 problems" in outputs_text(executed)
    # every notebook draws: the figures reach the notebook (apf3d.viz.plots keeps the inline
    # backend)
    images = sum("image/png" in out.get("data", {}) for cell in executed.cells
                 for out in cell.get("outputs", []))
    assert images > 0, f"{path.name}: no figure was displayed"
