"""The Colab notebooks run top to bottom on CPU with their tiny settings (MJX_PARKOUR_TINY=1).

Each notebook is executed with nbclient from the repository root in a fresh kernel, writing
into one temporary MJX_PARKOUR_WORKDIR shared by them all (notebook 03 evaluates, and notebook
04 distils, notebook 01's checkpoint when it finds one, else each trains its own). A failing
cell fails the test with the cell's traceback. The committed notebooks must have their outputs
cleared.

The kernels inherit tests/conftest.py's speed knobs (XLA CPU backend optimisation off, the
session's persistent compilation cache). NOTEBOOK_CELL_TIMEOUT_S sets the
per-cell timeout (default 600 s); NOTEBOOK_EXECUTED_DIR, if set, receives the executed
notebooks (outputs included), e.g. as CI artifacts.
"""

import json
import os
from pathlib import Path

import nbformat
import pytest

from mjx_parkour import checkpoint

pytestmark = pytest.mark.slow

nbclient = pytest.importorskip("nbclient")

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT_S = int(os.environ.get("NOTEBOOK_CELL_TIMEOUT_S", "600"))


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("notebooks")


@pytest.fixture
def kernel_env(workdir, monkeypatch):
    """Environment the kernel inherits: tiny settings, the shared workdir, the CPU."""
    monkeypatch.setenv("MJX_PARKOUR_TINY", "1")
    monkeypatch.setenv("MJX_PARKOUR_WORKDIR", str(workdir))
    monkeypatch.delenv("MJX_PARKOUR_CHECKPOINT", raising=False)
    monkeypatch.setenv("JAX_PLATFORMS", os.environ.get("JAX_PLATFORMS", "cpu"))
    return workdir


def execute(path: Path) -> nbformat.NotebookNode:
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        resources={"metadata": {"path": str(REPO)}},
    )
    try:
        client.execute()  # raises CellExecutionError (with the traceback) if a cell fails
    finally:
        if os.environ.get("NOTEBOOK_EXECUTED_DIR"):
            out = Path(os.environ["NOTEBOOK_EXECUTED_DIR"])
            out.mkdir(parents=True, exist_ok=True)
            nbformat.write(nb, out / path.name)
    return nb


def errors(nb: nbformat.NotebookNode) -> list[str]:
    return [
        f"{out.get('ename')}: {out.get('evalue')}"
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if out.get("output_type") == "error"
    ]


def test_the_four_notebooks_are_there():
    assert [p.name for p in NOTEBOOKS] == [
        "01_quickstart.ipynb",
        "02_moe_vs_mlp.ipynb",
        "03_custom_terrain.ipynb",
        "04_depth_student.ipynb",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"{path.name}: clear the outputs before committing "
                "(jupyter nbconvert --clear-output --inplace notebooks/*.ipynb)"
            )


def _artifacts_01(workdir: Path) -> None:
    assert (workdir / "terrain.png").stat().st_size > 0
    runs = [d for d in (workdir / "quickstart").iterdir() if (d / "checkpoints").is_dir()]
    assert len(runs) == 1
    run = runs[0]
    assert sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == [
        2,
        4,
    ]
    for name in ("config.json", "metrics.jsonl", "curves.png", "course.png"):
        assert (run / name).stat().st_size > 0, name


def _artifacts_02(workdir: Path) -> None:
    out = workdir / "moe_vs_mlp"
    for name in ("curves.png", "experts.png", "benchmark.png"):
        assert (out / name).stat().st_size > 0, name
    rows = [json.loads(line) for line in (out / "benchmark.jsonl").read_text().splitlines()]
    assert [row["config"] for row in rows] == ["baseline_modified", "moe_dense"]
    assert all(row["protocol"] == "statistical" for row in rows)
    moe = next(out.glob("moe_dense-*/metrics.jsonl")).read_text().splitlines()
    assert "gate/mean_weight_e4" in json.loads(moe[-1])


def _artifacts_03(workdir: Path) -> None:
    out = workdir / "custom_terrain"
    for name in ("stairs_profile.png", "grid_with_stairs.png", "stairs_paths.png"):
        assert (out / name).stat().st_size > 0, name
    row = json.loads((out / "stairs_result.json").read_text())
    assert set(row["by_type"]) == {"stairs"} and row["num_robots"] == 4


def _artifacts_04(workdir: Path) -> None:
    out = workdir / "depth_student"
    for name in ("frames.png", "course.png"):
        assert (out / name).stat().st_size > 0, name
    run = next(out.glob("distill_depth-*/"))
    assert checkpoint.all_steps(run) == [1, 2] and (run / "teacher_config.json").is_file()
    rows = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    assert [row["policy"] for row in rows] == ["student", "teacher"]
    assert rows[0]["field_seeds"] == rows[1]["field_seeds"] and rows[0]["num_robots"] == 2


ARTIFACTS = {"01": _artifacts_01, "02": _artifacts_02, "03": _artifacts_03, "04": _artifacts_04}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_on_cpu(path, kernel_env):
    nb = execute(path)
    assert errors(nb) == []
    ARTIFACTS[path.name[:2]](kernel_env)
