from minerail import _jitcache


def test_stale_machine_code_is_dropped_when_compiled_source_changes(tmp_path, monkeypatch):
    pkg = tmp_path / "pkg"
    (pkg / "sub" / "__pycache__").mkdir(parents=True)
    (pkg / "__pycache__").mkdir()
    src = pkg / "sub" / "kernel.py"
    src.write_text("import numba\n")
    (pkg / "cli.py").write_text("print('no compiled code')\n")
    cached = pkg / "sub" / "__pycache__" / "kernel.f-1.py311.nbc"
    monkeypatch.setattr(_jitcache, "_ROOT", pkg)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    _jitcache.ensure_fresh_cache()
    cached.write_bytes(b"machine code")
    assert not _jitcache.ensure_fresh_cache() and cached.exists()  # unchanged source: kept
    (pkg / "cli.py").write_text("print('changed, still no compiled code')\n")
    assert not _jitcache.ensure_fresh_cache() and cached.exists()
    src.write_text("import numba  # changed\n")
    assert _jitcache.ensure_fresh_cache()
    assert not cached.exists()


def test_a_compile_is_announced_once_and_a_terminal_only_by_default():
    import io

    import numba
    from numba.core import event

    class Pipe(io.StringIO):
        def isatty(self):
            return False

    assert _jitcache.announce_compiling(Pipe()) is None  # not a terminal: nothing installed
    out = io.StringIO()
    listener = _jitcache.announce_compiling(out, only_tty=False)
    try:
        assert out.getvalue() == ""  # nothing compiled yet
        numba.njit(lambda x: x + 1)(1)  # never cached: numba compiles it
        numba.njit(lambda x: x * 2)(3)
    finally:
        event.unregister("numba:compile", listener)
    assert out.getvalue() == _jitcache.COMPILING_NOTICE + "\n"
