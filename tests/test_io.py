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
