"""The result set's CSV: formatted in row chunks on two threads and hashed as it is written, it
must be the very bytes of one pyarrow write_csv call, and its manifest digest the file's own."""
import io
import types

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
import pytest

from cosim import setfiles


@pytest.mark.parametrize("n", [1, 7, setfiles.CSV_CHUNK - 1, setfiles.CSV_CHUNK,
                               setfiles.CSV_CHUNK + 1, 3 * setfiles.CSV_CHUNK + 11])
def test_chunked_csv_equals_one_write_csv(n):
    rng = np.random.default_rng(n)
    t, data = np.arange(n) * 1e-4, rng.standard_normal((n, 3)) * 10.0 ** rng.integers(-9, 9, 3)
    names = ["plant.y", "controller.u", "e"]
    res = types.SimpleNamespace(t=t, names=names, signals=dict(zip(names, data.T)))
    got = setfiles.Digesting(io.BytesIO())
    setfiles._write_csv(res, got)
    ref = io.BytesIO()
    pa_csv.write_csv(pa.table({"t": t, "plant.y": data[:, 0], "controller.u": data[:, 1],
                               "e": data[:, 2]}), ref,
                     pa_csv.WriteOptions(quoting_style="none", quoting_header="none"))
    assert got._f.getvalue() == ref.getvalue()
    assert got.digest()["bytes"] == len(ref.getvalue())
    assert got.digest()["sha256"] == __import__("hashlib").sha256(ref.getvalue()).hexdigest()
