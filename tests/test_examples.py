"""The notebooks of ``examples/`` (issue 27): stored without outputs, and each executed
(nbclient, the venv's ``python3`` kernel importing the tree under test) on its short
settings (``PIEZODOB_EXAMPLES_QUICK=1``) in a temporary directory, with a few key values
checked against bounds that do not come from what the notebooks printed."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

import piezodob  # noqa: E402  (after the skips: the dev tools are optional)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))
#: seconds a cell may take (the longest quick cell takes a few seconds here)
CELL_TIMEOUT = 240


def test_the_examples_are_there() -> None:
    names = {p.stem for p in NOTEBOOKS}
    assert {"01-identify-your-stage", "02-tune", "03-monte-carlo", "04-learn",
            "05-export-to-c", "06-rehearse-on-the-simulated-controller"} <= names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_a_notebook_is_stored_without_outputs(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)
    assert nb.cells[0].cell_type == "markdown"  # each explains what it does
    assert any("PIEZODOB_EXAMPLES_QUICK" in c.source for c in code)


def _run(path: Path, tmp_path: Path) -> str:
    """Execute ``path`` in ``tmp_path``; the text of all its outputs."""
    src = str(Path(piezodob.__file__).resolve().parents[1])  # the tree under test
    env = {"PIEZODOB_EXAMPLES_QUICK": "1", "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]),
           "PIEZODOB_CACHE_DIR": os.environ.get("PIEZODOB_CACHE_DIR",
                                                str(tmp_path / "cache"))}
    nb = nbformat.read(path, as_version=4)
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the kernel (and the commands it starts) inherit them
    try:
        client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                         resources={"metadata": {"path": str(tmp_path)}})
        client.execute()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    text = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            assert out.get("output_type") != "error", out
            if "text" in out:
                text.append(out["text"])
            text.extend(str(v) for k, v in out.get("data", {}).items() if k == "text/plain")
    return "\n".join(text)


def _num(pattern: str, text: str) -> float:
    m = re.search(pattern, text)
    assert m is not None, f"{pattern!r} not in the outputs:\n{text[-2000:]}"
    return float(m.group(1))


def test_identify_your_stage(tmp_path: Path) -> None:
    text = _run(EXAMPLES / "01-identify-your-stage.ipynb", tmp_path)
    # the PI fit contains the straight line: a real model explains most of the loop
    line = _num(r"best straight line: RMS ([\d.]+) %", text)
    pi = _num(r"PI model: ([\d.]+) %", text)
    assert pi < line / 5 and pi < 5.0  # and not the poor-fit verdict (5 % of range)
    assert (tmp_path / "model.json").is_file() and (tmp_path / "stage.csv").is_file()


def test_tune(tmp_path: Path) -> None:
    text = _run(EXAMPLES / "02-tune.ipynb", tmp_path)
    default = _num(r"default ([\d.e+-]+) um, tuned", text)
    tuned = _num(r"tuned ([\d.e+-]+) um", text)
    assert tuned <= default  # the defaults are in the first population; the best is kept


def test_monte_carlo(tmp_path: Path) -> None:
    text = _run(EXAMPLES / "03-monte-carlo.ipynb", tmp_path)
    assert _num(r"(\d+) runs: RMS error", text) == 32
    p50, p95 = _num(r"P50 ([\d.e+-]+)", text), _num(r"P95 ([\d.e+-]+)", text)
    assert 0 < p50 <= p95 <= _num(r"max ([\d.e+-]+) um", text)
    assert (tmp_path / "mc").is_dir()


def test_learn(tmp_path: Path) -> None:
    text = _run(EXAMPLES / "04-learn.ipynb", tmp_path)
    best = _num(r"kept iteration \d+: RMS ([\d.e+-]+) um", text)
    first = _num(r"without learning \(([\d.e+-]+) um\)", text)
    assert best <= first  # the guard keeps the best trial, iteration 0 included


def test_export_to_c(tmp_path: Path) -> None:
    text = _run(EXAMPLES / "05-export-to-c.ipynb", tmp_path)
    assert (tmp_path / "c-out").is_dir()
    if shutil.which("gcc"):
        assert _num(r"compiled (\d+) C builds", text) == 3


def test_rehearse_on_the_simulated_controller(tmp_path: Path) -> None:
    text = _run(EXAMPLES / "06-rehearse-on-the-simulated-controller.ipynb", tmp_path)
    inverse = _num(r"inverse feedforward: RMS ([\d.e+-]+) um", text)
    linear = _num(r"linear drive: +RMS ([\d.e+-]+) um", text)
    # the inverse takes the loop out: the straight-line drive keeps the loop's half width,
    # several micrometres over a 200 um sine
    assert inverse < linear / 2
    assert "sim-controller exit code" in text
    assert (tmp_path / "hw-identify" / "model.json").is_file()
