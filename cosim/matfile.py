"""A result set's .mat (MATLAB 5, uncompressed) in one pass: scipy.io.savemat's bytes, written
once and hashed as they pass (docs/results.md; docs/master.md, "Result sets").

savemat writes each matrix behind a placeholder tag and seeks back to fill in its size, and
copies every array into bytes first; so its file had to be read back for the manifest's digest,
and a 200 s recording (every signal in `data` and again in `signals`, 368 MB) cost three copies
and a second read. Here the sizes are known before the first byte: the double arrays (`t`,
`data` as its columns, each signal of `signals`) are written as MAT-file elements straight from
the recording's memory, the tags and headers laid out as scipy's VarWriter5 lays them out; every
other variable (names, metadata, scenario, complete) is scipy's own bytes, made in memory.
tests/cosim/test_matfile.py checks the bytes against savemat's.
"""
from __future__ import annotations

import io
import struct

import numpy as np

MI_INT8, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX = 1, 5, 6, 9, 14  # MAT-file 5 data types
MX_STRUCT, MX_DOUBLE = 2, 6  # array classes
MAX_FIELD = 64  # savemat(long_field_names=True)
OPTIONS = {"unicode_strings": True, "long_field_names": True, "do_compression": False,
           "oned_as": "row"}  # savemat's, with the result set's long_field_names


class Columns:
    """An (n, len(columns)) matrix given as its columns (1-D float64 arrays of n): the recording's
    `data`, never made as one array."""

    def __init__(self, columns, n):
        self.columns, self.n = list(columns), n

    def array(self):
        """The matrix itself (column-major), for scipy's writer."""
        out = np.empty((self.n, len(self.columns)), order="F")
        for j, c in enumerate(self.columns):
            out[:, j] = c
        return out


def _element(mtype, data):
    """A small data element: in its tag when it fits 4 bytes, else tag, data, padding to 8."""
    if len(data) <= 4:
        return struct.pack("<HH", mtype, len(data)) + data.ljust(4, b"\0")
    return struct.pack("<II", mtype, len(data)) + data + b"\0" * (-len(data) % 8)


def _header(dims, mclass, name):
    """Array flags, dimensions and name of a matrix (VarWriter5.write_header)."""
    return (struct.pack("<IIII", MI_UINT32, 8, mclass, 0)
            + _element(MI_INT32, struct.pack(f"<{len(dims)}i", *dims)) + _element(MI_INT8, name))


def _double(dims, name, columns):
    """[chunks] of a real double matrix whose column-major data is `columns` in turn."""
    nbytes = sum(c.nbytes for c in columns)
    return [_header(dims, MX_DOUBLE, name), struct.pack("<II", MI_DOUBLE, nbytes),
            *[memoryview(c) for c in columns]]


def _plain(x):
    """A 1-D or 2-D float64 array savemat writes as it is, with at least one sample."""
    return (isinstance(x, np.ndarray) and x.dtype == np.float64 and x.dtype.isnative
            and x.ndim in (1, 2) and x.size > 0)


def _ours(x):
    """What this module writes itself: Columns, plain double arrays, and dicts of them."""
    if isinstance(x, Columns):
        return x.n > 0 and all(_plain(c) and c.ndim == 1 and len(c) == x.n for c in x.columns)
    if isinstance(x, dict):
        return bool(x) and all(isinstance(k, str) and k[:1].isalpha() and len(k) < MAX_FIELD
                               and _ours(v) for k, v in x.items())
    return _plain(x)


def _matrix(name, x):
    """[chunks] of one matrix (its tag first), as VarWriter5.write writes it."""
    if isinstance(x, Columns):
        body = _double((x.n, len(x.columns)), name,
                       [np.ascontiguousarray(c) for c in x.columns])
    elif isinstance(x, dict):
        length = max(len(k) for k in x) + 1
        names = b"".join(k.encode("latin1").ljust(length, b"\0") for k in x)
        body = [_header((1, 1), MX_STRUCT, name), _element(MI_INT32, struct.pack("<i", length)),
                _element(MI_INT8, names)]
        for v in x.values():
            body += _matrix(b"", v)
    else:
        dims = (1, len(x)) if x.ndim == 1 else x.shape  # oned_as="row"
        body = _double(dims, name, [np.asarray(x, order="F").reshape(-1, order="F")])
    size = sum(len(c) if isinstance(c, bytes) else c.nbytes for c in body)
    return [struct.pack("<II", MI_MATRIX, size), *body]


def _scipy(name, value):
    """scipy's bytes of one variable (no file header)."""
    from scipy.io.matlab import _mio5  # why here: scipy.io is only needed for .mat output
    buf = io.BytesIO()
    _mio5.MatFile5Writer(buf, **OPTIONS).put_variables({name: value}, write_header=False)
    return buf.getvalue()


def write(mdict, f):
    """savemat(f, mdict, long_field_names=True, do_compression=False)'s bytes, to f.write in
    order (a file, or one that hashes what passes)."""
    from scipy.io.matlab import _mio5  # why here: as _scipy
    head = io.BytesIO()
    _mio5.MatFile5Writer(head, **OPTIONS).write_file_header()
    f.write(head.getvalue())
    for name, value in mdict.items():
        if _ours(value):
            for chunk in _matrix(name.encode("latin1"), value):
                f.write(chunk)
        else:
            f.write(_scipy(name, value.array() if isinstance(value, Columns) else value))
