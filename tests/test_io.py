"""minerail.io: the one writer of files (atomic writes, JSON, Parquet, NPZ)."""

import json

import numpy as np
import pandas as pd

from minerail import io as mio


def _frame():
    rng = np.random.default_rng(3)
    return pd.DataFrame({"time_s": np.arange(50) * 0.01, "speed_mps": rng.normal(size=50),
                         "section": np.arange(50, dtype=np.int64) % 3,
                         "spin": rng.random(50) > 0.5, "schedule": ["ieg", "linear"] * 25})


def test_parquet_is_zstd_deterministic_and_reads_back_what_pandas_default_wrote(tmp_path):
    import pyarrow.parquet as pq

    frame = _frame()
    rec = mio.write_parquet(tmp_path / "a.parquet", frame)
    assert rec["rows"] == 50 and rec == mio.file_record(tmp_path / "a.parquet", rows=50)
    assert mio.parquet_bytes(frame) == (tmp_path / "a.parquet").read_bytes()
    meta = pq.ParquetFile(tmp_path / "a.parquet").metadata
    assert meta.row_group(0).column(0).compression == "ZSTD"
    # the writer this replaced (pandas' default, snappy): the same columns, values and dtypes
    frame.to_parquet(tmp_path / "b.parquet", index=False)
    a, b = mio.read_table(tmp_path / "a.parquet"), pd.read_parquet(tmp_path / "b.parquet")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    pd.testing.assert_frame_equal(a, frame, check_exact=True)


def test_json_and_npz(tmp_path):
    mio.atomic_write_json(tmp_path / "m.json", {"b": np.float64(0.5), "a": np.arange(2)})
    text = (tmp_path / "m.json").read_text()
    assert text == json.dumps({"a": [0, 1], "b": 0.5}, indent=2, sort_keys=True) + "\n"
    assert mio.read_manifest(tmp_path, "m.json") == {"a": [0, 1], "b": 0.5}
    assert mio.read_manifest(tmp_path) is None
    arrays = {"q": np.arange(6.0).reshape(2, 3), "n": np.array([1, 2])}
    assert mio.npz_bytes(arrays) == mio.npz_bytes(dict(reversed(arrays.items())))
    mio.atomic_write(tmp_path / "t.npz", mio.npz_bytes(arrays))
    back = mio.load_npz(tmp_path / "t.npz")
    assert sorted(back) == ["n", "q"] and np.array_equal(back["q"], arrays["q"])


def test_atomic_output_renames_a_whole_file_and_leaves_nothing_on_an_error(tmp_path):
    import pytest

    dest = tmp_path / "sub" / "out.bin"
    with mio.atomic_output(dest) as tmp:
        assert tmp.parent == dest.parent and tmp.name.startswith(".out.bin.")
        tmp.write_bytes(b"new")
    assert dest.read_bytes() == b"new"
    with pytest.raises(RuntimeError), mio.atomic_output(dest) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("the disk filled up")
    assert dest.read_bytes() == b"new" and sorted(p.name for p in dest.parent.iterdir()) == \
        ["out.bin"]


def test_atomic_output_can_keep_the_files_own_name(tmp_path):
    """For a writer that records the file's name in the file (torch.save names its archive
    after it): the temporary file has the name, in a hidden folder beside ``path``."""
    import os
    import stat

    import pytest

    dest = tmp_path / "policy.pt"
    with mio.atomic_output(dest, keep_name=True) as tmp:
        assert tmp.name == "policy.pt" and tmp.parent.parent == tmp_path
        assert tmp.parent.name.startswith(".policy.pt.") and tmp.exists()
        tmp.write_bytes(b"weights")
    assert dest.read_bytes() == b"weights" and os.listdir(tmp_path) == ["policy.pt"]
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(dest.stat().st_mode) == 0o666 & ~mask
    with pytest.raises(RuntimeError), mio.atomic_output(dest, keep_name=True) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("the disk filled up")
    assert dest.read_bytes() == b"weights" and os.listdir(tmp_path) == ["policy.pt"]
