"""One house (issue "One house", items 4 and 5): every file the package writes goes through
:mod:`minerail.io`, and no module of the package imports ``importlib``.

Writes. :func:`find_writes` reads a module's source with :mod:`ast` (nothing is run) and lists
every call that makes or writes a file itself: ``open`` and its relatives with a mode that
writes, ``Path.open("w")``, ``os.open`` with a writing flag, ``.write_text``, ``.write_bytes``,
``.touch``, ``.savefig``, ``.save`` (PIL, openpyxl, SB3, ``torch.save``, ``np.save``),
``np.savez*``, ``np.savetxt``, ``.tofile``, ``pickle.dump``/``json.dump`` and the like, the
pandas writers given a path (``to_csv()`` without one returns a string), pyarrow's file
writers, ``zipfile.ZipFile``/``tarfile`` in a writing mode, ``shutil.copy*``/``move``,
``os.replace``/``rename``/``link``/``symlink``, ``Path.replace``/``rename``, ``extractall`` and
``tempfile``'s named or anonymous files. Such a call is fine when what it writes is

- a name bound (every binding of it in its function) by ``with atomic_output(...) as NAME``
  from :mod:`minerail.io`: the temporary file ``atomic_output`` renames into place when the
  block ends; or
- a name bound to an ``io.BytesIO()``/``io.StringIO()`` (memory, not a file);

and calls of minerail's own functions (a name imported from minerail, ``self``) are checked
where those are defined. What stays is in :data:`ALLOWED`, each with its reason.

What the check does not follow: a path passed on to another function (no function here takes
the temporary file of another as a parameter; ``minerail export`` hands on the open
``ZipFile`` instead), a mode held in a variable of ``Path.open`` (none), writes into a member of
an archive already open for writing (``ZipFile.open(name, "w")``, ``writestr``: the archive's
own opening is what is checked) and ``os.write`` to a descriptor (pipes here; a file's
descriptor comes from an ``os.open`` that is checked).

Imports. The package imports its modules with plain import statements, so that the import
graph (tests/test_layers.py, import-linter) sees every one: no ``importlib`` and no
``__import__``, except the two readers of data in :data:`IMPORTLIB_ALLOWED`, which import no
module.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "minerail"
IO_MODULE = "minerail.io"  # the one module that writes files itself

#: (module, function, call) -> why it writes a file itself
ALLOWED = {
    ("minerail.cli", "main", "os.open"):
        "/dev/null put in place of a closed stdout (the reader of '| head' went away): no file "
        "is written",
    ("minerail.commands._common", "_probe_writable", "tempfile.mkstemp"):
        "the check that --out can be written before any work: an empty file, removed at once",
    ("minerail.cosim.fmu", "FMUBackend._start", "tempfile.TemporaryFile"):
        "the FMU worker's shared-memory page in /dev/shm: a file without a name (unlinked as "
        "it is made), gone when closed",
    ("minerail.cosim.fmu", "FMUBackend._start", "open"):
        "the FMU worker's log (the stdout and stderr of its process): appended to while the "
        "worker runs, so it cannot be written whole and renamed",
    ("minerail.cosim.fmu", "FMUBackend.keep_log_in", "open"):
        "the worker's log moved into the run folder: what was logged so far is appended to "
        "it, then the worker appends the rest",
    ("minerail.cosim.fmu", "FMUBackend.keep_log_in", "shutil.copyfileobj"):
        "the same: the log so far, copied into the log file just opened for appending",
    ("minerail.cosim.export", "_copy_sources", "shutil.copy2"):
        "staging: the minerail sources copied into the build's temporary folder, which "
        "pythonfmu zips into the FMU; the FMU reaches its place through atomic_output "
        "(_publish)",
    ("minerail.cosim.export", "export_fmu", "shutil.copy2"):
        "staging: the slave script copied into the build's temporary folder (as above)",
    ("minerail.cosim.export", "_add_to_fmu", "zipfile.ZipFile"):
        "the compiled numba cache appended to the scratch FMU pythonfmu built in the "
        "temporary folder, before _publish copies it into place through atomic_output",
}

#: module -> the part of importlib it uses, and why that is no hidden import
IMPORTLIB_ALLOWED = {
    "minerail.config": ("importlib.resources",
                        "reads the preset files shipped in the package (data); imports no "
                        "module"),
    "minerail.experiments.manifest": ("importlib.metadata",
                                      "reads the installed distributions' versions for the "
                                      "manifest (data); imports no module"),
}

_WRITE_CHARS = set("wax+")
_MODE = re.compile(r"[rwaxbtU+]+")
_OPENERS = {"open", "io.open", "codecs.open", "gzip.open", "bz2.open", "lzma.open",
            "tarfile.open", "os.fdopen"}
_OS_WRITE_FLAGS = {"O_WRONLY", "O_RDWR", "O_CREAT", "O_APPEND", "O_TRUNC"}
_PATH_WRITERS = {"write_text", "write_bytes", "touch", "symlink_to", "hardlink_to"}
_FRAME_WRITERS = {"to_csv", "to_json", "to_html", "to_latex", "to_markdown", "to_string",
                  "to_xml", "to_parquet", "to_excel", "to_pickle", "to_feather", "to_hdf",
                  "to_stata", "to_orc"}
_DUMPERS = {"pickle.dump", "json.dump", "marshal.dump", "yaml.dump", "joblib.dump",
            "tomli_w.dump"}
_SHUTIL = {"shutil.copy", "shutil.copy2", "shutil.copyfile", "shutil.copytree", "shutil.move",
           "shutil.copyfileobj"}
_OS_MOVES = {"os.replace", "os.rename", "os.renames", "os.link", "os.symlink"}
_TEMPFILES = {"tempfile.mkstemp", "tempfile.mktemp", "tempfile.NamedTemporaryFile",
              "tempfile.TemporaryFile"}
_ARROW_WRITERS = {"write_table", "write_feather", "write_csv", "write_dataset",
                  "write_to_dataset"}
_ARROW_OPENERS = {"ParquetWriter", "RecordBatchFileWriter", "RecordBatchStreamWriter"}
_MEMORY = {"io.BytesIO", "io.StringIO"}


@dataclass(frozen=True)
class Finding:
    module: str
    function: str
    line: int
    call: str


def _arg(call: ast.Call, pos: int, *names: str) -> ast.expr | None:
    for kw in call.keywords:
        if kw.arg in names:
            return kw.value
    return call.args[pos] if len(call.args) > pos else None


def _writes(mode: ast.expr | None, default: str = "r") -> bool:
    if mode is None:
        return bool(set(default) & _WRITE_CHARS)
    if isinstance(mode, ast.Constant) and isinstance(mode.value, str):
        return bool(set(mode.value) & _WRITE_CHARS)
    return True  # a mode this check cannot read counts as a write


def _given(node: ast.expr | None) -> bool:
    return node is not None and not (isinstance(node, ast.Constant) and node.value is None)


class _Module:
    """The names a module imports (local name -> dotted name), to read calls by their
    origin: ``np.savez`` is ``numpy.savez``, ``greedy.save`` minerail's own."""

    def __init__(self, tree: ast.Module, module: str):
        self.alias: dict[str, str] = {}
        package = module.rsplit(".", 1)[0]
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.asname:
                        self.alias.setdefault(a.asname, a.name)
                    else:
                        top = a.name.split(".")[0]
                        self.alias.setdefault(top, top)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                for a in node.names:
                    self.alias.setdefault(a.asname or a.name, f"{base}.{a.name}")

    def qual(self, node: ast.expr) -> str | None:
        if isinstance(node, ast.Name):
            return self.alias.get(node.id, node.id)
        if isinstance(node, ast.Attribute):
            base = self.qual(node.value)
            return None if base is None else f"{base}.{node.attr}"
        return None


class _Scope:
    """The names one function (or the module) binds, and which of them are bound only to an
    atomic_output's temporary file or to memory."""

    def __init__(self, node: ast.AST, mod: _Module):
        self.bound: set[str] = set()
        safe: set[str] = set()
        unsafe: set[str] = set()

        def bind(target: ast.AST, is_safe: bool = False) -> None:
            for n in ast.walk(target):
                if isinstance(n, ast.Name):
                    self.bound.add(n.id)
                    (safe if is_safe else unsafe).add(n.id)

        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            for a in ast.walk(node.args):
                if isinstance(a, ast.arg):
                    self.bound.add(a.arg)
                    unsafe.add(a.arg)
        body = node.body if isinstance(node.body, list) else [node.body]
        todo: list[ast.AST] = list(body)
        while todo:
            n = todo.pop()
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                self.bound.add(n.name)
                unsafe.add(n.name)
                continue  # a scope of its own
            if isinstance(n, ast.Lambda):
                continue
            if isinstance(n, ast.With | ast.AsyncWith):
                for item in n.items:
                    if item.optional_vars is not None:
                        bind(item.optional_vars, self._safe_source(item.context_expr, mod))
            elif isinstance(n, ast.Assign):
                one = len(n.targets) == 1 and isinstance(n.targets[0], ast.Name)
                for t in n.targets:
                    bind(t, one and self._memory(n.value, mod))
            elif isinstance(n, ast.AnnAssign | ast.AugAssign):
                bind(n.target)
            elif isinstance(n, ast.For | ast.AsyncFor | ast.comprehension):
                bind(n.target)
            elif isinstance(n, ast.NamedExpr):
                bind(n.target)
            elif isinstance(n, ast.ExceptHandler) and n.name:
                self.bound.add(n.name)
                unsafe.add(n.name)
            elif isinstance(n, ast.Import | ast.ImportFrom):
                for a in n.names:
                    name = a.asname or a.name.split(".")[0]
                    self.bound.add(name)
                    unsafe.add(name)
            todo.extend(ast.iter_child_nodes(n))
        self.safe = safe - unsafe  # every binding of the name is a safe one

    @staticmethod
    def _memory(value: ast.expr, mod: _Module) -> bool:
        return isinstance(value, ast.Call) and mod.qual(value.func) in _MEMORY

    @classmethod
    def _safe_source(cls, value: ast.expr, mod: _Module) -> bool:
        return cls._memory(value, mod) or (isinstance(value, ast.Call) and
                                           mod.qual(value.func) == f"{IO_MODULE}.atomic_output")


def _rule(call: ast.Call, mod: _Module) -> tuple[str, list[ast.expr | None]] | None:
    """(what the call is, the expressions naming what it writes) if it writes a file."""
    func = call.func
    qual = mod.qual(func)
    last = func.attr if isinstance(func, ast.Attribute) else (func.id if isinstance(
        func, ast.Name) else "")
    receiver = func.value if isinstance(func, ast.Attribute) else None
    own = (isinstance(receiver, ast.Name) and receiver.id in ("self", "cls")) or (
        isinstance(receiver, ast.Call) and isinstance(receiver.func, ast.Name)
        and receiver.func.id == "super")
    if own or (qual or "").startswith("minerail."):
        return None  # minerail's own code (a function, a method), checked where it is defined
    if qual in _OPENERS:
        mode = _arg(call, 1, "mode")
        if _writes(mode, "r"):
            return qual, [_arg(call, 0, "file", "name", "filename", "fileobj", "fd")]
        return None
    if qual == "os.open":
        flags = _arg(call, 1, "flags")
        names = {n.id if isinstance(n, ast.Name) else n.attr
                 for n in ast.walk(flags) if isinstance(n, ast.Name | ast.Attribute)} \
            if flags is not None else set()
        return (qual, [_arg(call, 0, "path")]) if names & _OS_WRITE_FLAGS else None
    if qual in ("zipfile.ZipFile", "tarfile.TarFile"):
        return (qual, [_arg(call, 0, "file", "name")]) \
            if _writes(_arg(call, 1, "mode"), "r") else None
    if last == "open" and receiver is not None:  # Path.open(mode)
        mode = _arg(call, 0, "mode")
        if isinstance(mode, ast.Constant) and isinstance(mode.value, str) \
                and _MODE.fullmatch(mode.value) and _writes(mode):
            return ".open", [receiver]
        return None
    if last in _PATH_WRITERS and receiver is not None:
        return f".{last}", [receiver]
    if last == "savefig":
        return ".savefig", [_arg(call, 0, "fname")]
    if qual == "torch.save":
        return qual, [_arg(call, 1, "f")]
    if qual in ("numpy.save", "numpy.savez", "numpy.savez_compressed", "numpy.savetxt"):
        return qual, [_arg(call, 0, "file", "fname")]
    if last == "save" and receiver is not None:  # PIL, openpyxl, SB3 ...
        return ".save", [_arg(call, 0, "fp", "filename", "path", "file")]
    if last == "tofile":
        return ".tofile", [_arg(call, 0, "fid", "file")]
    if qual in _DUMPERS:
        return qual, [_arg(call, 1, "fp", "file", "stream", "filename", "fd")]
    if last in _FRAME_WRITERS and receiver is not None:
        target = _arg(call, 0, "path_or_buf", "buf", "path", "excel_writer", "fname")
        return (f".{last}", [target]) if _given(target) else None
    if qual in _SHUTIL or qual in _OS_MOVES:
        return qual, [_arg(call, 1, "dst", "fdst")]
    if last in ("replace", "rename") and receiver is not None and len(call.args) == 1 \
            and not call.keywords:  # Path.replace(target); str.replace takes two
        return f".{last}", [call.args[0]]
    if qual in _TEMPFILES:
        return qual, []
    if last in _ARROW_WRITERS and (len(call.args) >= 2 or any(
            kw.arg in ("where", "dest", "output_file", "base_dir", "root_path")
            for kw in call.keywords)):
        return f".{last}", [_arg(call, 1, "where", "dest", "output_file", "base_dir",
                                 "root_path")]
    if last in _ARROW_OPENERS:
        return f".{last}", [_arg(call, 0, "where", "sink")]
    if last == "extractall":
        return ".extractall", []
    if last in ("imsave", "imwrite"):
        return f".{last}", [_arg(call, 0, "fname", "uri", "filename")]
    return None


def find_writes(source: str, module: str) -> list[Finding]:
    """Every call in ``source`` (the module ``module``) that writes a file itself, except
    those whose target is an atomic_output temporary file or memory (see the docstring)."""
    tree = ast.parse(source)
    mod = _Module(tree, module)
    found: list[Finding] = []

    def safe(node: ast.expr | None, scopes: list[_Scope]) -> bool:
        if not isinstance(node, ast.Name):
            return False
        for scope in reversed(scopes):  # the innermost scope that binds the name
            if node.id in scope.bound:
                return node.id in scope.safe
        return False

    def visit(node: ast.AST, scopes: list[_Scope], where: list[str]) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                visit(child, [*scopes, _Scope(child, mod)], [*where, child.name])
                continue
            if isinstance(child, ast.Lambda):
                visit(child, [*scopes, _Scope(child, mod)], [*where, "<lambda>"])
                continue
            if isinstance(child, ast.ClassDef):
                visit(child, scopes, [*where, child.name])
                continue
            if isinstance(child, ast.Call):
                hit = _rule(child, mod)
                if hit is not None:
                    call, targets = hit
                    if not (targets and all(safe(t, scopes) for t in targets)):
                        found.append(Finding(module, ".".join(where) or "<module>",
                                             child.lineno, call))
            visit(child, scopes, where)

    visit(tree, [_Scope(tree, mod)], [])
    return found


def _modules() -> dict[str, str]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path.read_text(encoding="utf-8")
    return out


def test_only_minerail_io_writes_files():
    modules = _modules()
    assert IO_MODULE in modules and len(modules) > 50
    found = [f for name, src in modules.items() if name != IO_MODULE
             for f in find_writes(src, name)]
    stray = [f for f in found if (f.module, f.function, f.call) not in ALLOWED]
    assert not stray, ("these write a file themselves: write through minerail.io "
                       "(atomic_write, atomic_write_text, atomic_write_json, write_parquet, "
                       "atomic_save_figure, or atomic_output for a writer that needs a file "
                       "name), or add the call to ALLOWED with its reason:\n"
                       + "\n".join(f"  {f.module}:{f.line} in {f.function}: {f.call}"
                                   for f in stray))
    used = {(f.module, f.function, f.call) for f in found}
    assert not set(ALLOWED) - used, f"ALLOWED lists calls that are gone: {set(ALLOWED) - used}"


def test_minerail_io_itself_is_seen_writing():
    """The check reads io.py's own writes as writes (those are the ones meant to stay)."""
    calls = {f.call for f in find_writes(_modules()[IO_MODULE], IO_MODULE)}
    assert {"open", "os.open", "os.replace", "tempfile.mkstemp"} <= calls


BAD = '''
import json
import shutil
import numpy as np
import torch
from pathlib import Path
from minerail.io import atomic_output


def write(path, fig, frame, obj, wb):
    open(path, "w").write("x")
    Path(path).write_text("x")
    with Path(path).open("ab") as fh:
        fh.write(b"x")
    fig.savefig(path, dpi=100)
    frame.to_csv(path, index=False)
    torch.save(obj, path)
    np.savez(path, a=obj)
    json.dump(obj, fh)
    shutil.copy2(path, path + ".bak")
    wb.save(path)
    with atomic_output(path) as tmp:
        pass
    tmp = path  # bound again: no longer only the temporary file
    open(tmp, "wb")


class Thing:
    def method(self, path):
        self.path.write_bytes(b"")
        path.replace(path.with_suffix(".old"))
'''

GOOD = '''
from io import BytesIO
from pathlib import Path
from minerail.io import atomic_output, atomic_write
from minerail.experiments import greedy


def write(path, fig, frame, image, obj):
    with atomic_output(path) as tmp:
        image.save(tmp, format="GIF")
        with open(tmp, "wb") as fh:
            fh.write(b"x")
    buf = BytesIO()
    fig.savefig(buf, format="png")
    atomic_write(path, buf.getvalue())
    text = frame.to_csv(index=False)
    with open(path) as fh, Path(path).open("rb") as gh:
        fh.read(), gh.read()
    greedy.save(path, frame)  # minerail's own: checked where it is defined
    return text.replace("a", "b")
'''


def test_the_write_check_can_fail():
    found = find_writes(BAD, "minerail.bad")
    assert [(f.function, f.call) for f in found] == [
        ("write", "open"), ("write", ".write_text"), ("write", ".open"),
        ("write", ".savefig"), ("write", ".to_csv"), ("write", "torch.save"),
        ("write", "numpy.savez"), ("write", "json.dump"), ("write", "shutil.copy2"),
        ("write", ".save"), ("write", "open"), ("Thing.method", ".write_bytes"),
        ("Thing.method", ".replace")]
    assert find_writes(GOOD, "minerail.good") == []


# ---- importlib ---------------------------------------------------------------------------


def find_importlib(source: str) -> list[tuple[int, str]]:
    """(line, what) of every import of importlib and every ``__import__`` call."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names
                    if a.name.split(".")[0] == "importlib"]
        elif isinstance(node, ast.ImportFrom) and not node.level \
                and (node.module or "").split(".")[0] == "importlib":
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id == "__import__":
            out.append((node.lineno, "__import__"))
    return sorted(out)


def test_no_module_imports_importlib():
    found = {name: find_importlib(src) for name, src in _modules().items()}
    found = {name: hits for name, hits in found.items() if hits}
    stray = {name: hits for name, hits in found.items()
             if name not in IMPORTLIB_ALLOWED
             or any(what != IMPORTLIB_ALLOWED[name][0] for _, what in hits)}
    assert not stray, ("import the module with a plain import statement (function-local if "
                       f"it must stay lazy), so that import-linter sees it: {stray}")
    assert set(found) == set(IMPORTLIB_ALLOWED), "IMPORTLIB_ALLOWED lists a module that no " \
        "longer uses importlib"


def test_the_importlib_check_can_fail():
    src = ("import importlib\nimport importlib.util\nfrom importlib import import_module\n"
           "def f():\n    return __import__('sys')\nfrom importlib import resources\n")
    assert find_importlib(src) == [(1, "importlib"), (2, "importlib.util"),
                                   (3, "importlib.import_module"), (5, "__import__"),
                                   (6, "importlib.resources")]
    assert find_importlib("import importlib_metadata\nfrom . import importlib\n") == []
