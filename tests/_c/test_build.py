"""The C engine: built at install, its generated header current."""

from __future__ import annotations

from pathlib import Path

from piezodob._c import _core, gen, include_dir


def test_built_in_double_precision() -> None:
    info = _core.build_info()
    assert info["real_bytes"] == 8
    assert info["compiler"]


def test_generated_layout_header_is_current() -> None:
    # a layout changed in Python without `python -m piezodob._c.gen` fails here
    assert (include_dir() / gen.HEADER).read_text(encoding="utf-8") == gen.render()


def test_layout_macros_follow_the_declaration() -> None:
    from piezodob.control.pid import PID_PARAMS

    text = gen.render()
    for name in PID_PARAMS.names():
        if "[" in name:
            continue
        macro = "PZD_PID_FF_PARAMS_" + name.replace(".", "_").upper()
        assert f"#define {macro} {PID_PARAMS.index(name)}\n" in text
    assert f"#define PZD_PID_FF_PARAMS_SIZE {PID_PARAMS.size}\n" in text


def test_spin_is_the_recurrence_it_documents() -> None:
    import math

    acc = 0.0
    for _ in range(500):
        acc = acc * 0.9999999 + math.sin(acc + 0.25)
    assert _core.spin(500, 0.25) == acc  # the same libm sin, the same order
    assert _core.spin(0, 1.0) == 0.0


def test_an_unbuilt_source_tree_says_how_to_build(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import os
    import shutil
    import subprocess
    import sys

    import piezodob

    src = tmp_path / "src"
    shutil.copytree(piezodob.__path__[0], src / "piezodob",
                    ignore=shutil.ignore_patterns("*.so", "*.pyd", "__pycache__"))
    out = subprocess.run([sys.executable, "-c", "import piezodob"], capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(src)},
                         check=False)
    assert out.returncode != 0
    assert "piezodob's C engine is not built" in out.stderr
    assert "pip install -e ." in out.stderr


def test_a_build_from_other_sources_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # the engine compiled from one set of C sources must not run beside another (a
    # header edited without a rebuild would read the blocks at old offsets)
    import os
    import shutil
    import subprocess
    import sys

    import piezodob
    from piezodob._c import _sources

    here = Path(piezodob.__path__[0])
    assert _core.source_hash() == _sources.source_hash(here / "_c")
    pkg = tmp_path / "src" / "piezodob"
    shutil.copytree(here, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    code = "import piezodob; print('imported')"
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "src")}
    ok = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                        check=False)
    assert ok.stdout.strip() == "imported", ok.stderr[-500:]
    header = pkg / "_c" / "include" / "pzd_layouts.h"
    header.write_text(header.read_text(encoding="utf-8") + "\n/* edited */\n", encoding="utf-8")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=False)
    assert out.returncode != 0
    assert "was built from other C sources" in out.stderr
