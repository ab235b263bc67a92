"""Build the test FMUs (never committed as binaries) and make broken variants of them.

``locomotive(dir)`` is ``minerail fmu export`` of a config; ``faulty(dir)`` the same model
with the fault injection of ``faulty_locomotive.py``; ``mutate(src, dest, edit)`` rewrites an
FMU's modelDescription.xml (or drops files) to make FMUs that lie about themselves.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path

HERE = Path(__file__).parent
FAULTY_SCRIPT = HERE / "faulty_locomotive.py"


def locomotive(dest_dir: Path, config: str = "paper", name: str = "loco.fmu",
               precompile: bool = False) -> Path:
    """The exported locomotive; its numba cache is built and shipped only with
    ``precompile`` (the worker of the tests imports minerail itself and does not need it)."""
    from minerail.config import load_config
    from minerail.cosim.export import export_fmu

    return export_fmu(load_config(config), Path(dest_dir) / name, precompile=precompile)


def faulty(dest_dir: Path, config: str = "paper") -> Path:
    from minerail.config import load_config
    from minerail.cosim.export import export_fmu

    return export_fmu(load_config(config), Path(dest_dir) / "faulty.fmu", script=FAULTY_SCRIPT,
                      precompile=False)


def mutate(src: Path, dest: Path, edit: Callable[[str], str] = lambda x: x,
           drop: Callable[[str], bool] = lambda name: False) -> Path:
    """A copy of ``src`` whose modelDescription.xml is ``edit(text)`` and without the
    members for which ``drop(name)`` is true."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            if drop(item.filename):
                continue
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode("utf-8")).encode("utf-8")
            zout.writestr(item, data)
    return Path(dest)


def retag(text: str, variable: str, old: str, new: str) -> str:
    """Replace ``old`` by ``new`` inside the ScalarVariable element named ``variable``."""
    start = text.index(f'name="{variable}"')
    start = text.rindex("<ScalarVariable", 0, start)
    end = text.index("</ScalarVariable>", start)
    block = text[start:end]
    assert old in block, (variable, old, block)
    return text[:start] + block.replace(old, new, 1) + text[end:]
