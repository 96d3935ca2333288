"""rig/streamer.py, target mode's non-real-time half, against the loop's side (rig/target.py's
SharedRows and Stream.put) in one process: the rows it sends and logs, the outbox's replies, in
order, and a full outbox handing back what does not fit. The processes themselves are tested in
tests/rig/test_target.py (a SIGKILLed server's log holds every sample)."""
import os
import socket
import types

import numpy as np

from rig import streamer as S
from rig import target as T
from rig.log import sample_line


def _receiver():
    r = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    r.bind(("127.0.0.1", 0))
    r.settimeout(2.0)
    return r


def test_rows_are_sent_in_blocks_and_logged_as_the_log_writes_them(tmp_path):
    shared = T.SharedRows(25)
    for k in range(25):
        shared.rows[k] = (k, 0.5 * k, 2.0 * k, 2.0 * k, 0.0, 0.0, 0.0, 1000 * k, 5000, k * 101_000)
    shared.head[S.DONE], shared.head[S.T0] = 25, 3_000_000_000
    rx, tx = _receiver(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    log = os.open(tmp_path / "log.csv", os.O_WRONLY | os.O_CREAT, 0o600)
    st = S.Stream(shared.map, tx, rx.getsockname(), 3, 65534, log, 1.0, 25, T.ROW, 10)
    st._send(25, False)            # two whole blocks; the last 5 rows wait for the end
    assert shared.head[S.SENT] == 20
    st._send(25, True)
    st._log(25, True)
    os.close(log)
    got = [rx.recv(65536) for _ in range(3)]
    header = len(got[-1]) - 5 * T.ROW * 8
    assert [len(g) - header for g in got] == [10 * T.ROW * 8, 10 * T.ROW * 8, 5 * T.ROW * 8]
    assert [int.from_bytes(g[1:3], "little") for g in got] == [65534, 65535, 0]   # seq wraps
    assert shared.head[S.SEQ] == 1
    rows = np.frombuffer(b"".join(g[header:] for g in got), dtype="<f8").reshape(-1, T.ROW)
    assert np.array_equal(rows, shared.rows)
    lines = (tmp_path / "log.csv").read_text().splitlines(keepends=True)
    # wall: deadline 0 (3 s on the clock) less the log's t0 (1 s), + the sample's start after it
    assert lines == [sample_line(k, 2.0 + k * 1e-4 + k * 1e-6, 2.0 * k, 2.0 * k, 0.5 * k)
                     for k in range(25)]


def test_the_outbox_sends_the_loop_s_replies_in_order_and_hands_back_what_does_not_fit():
    shared = T.SharedRows(1)
    loop_side = types.SimpleNamespace(shared=shared)
    rx, tx = _receiver(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = rx.getsockname()
    replies = [(bytes([i]) * (10 + i), addr) for i in range(S.OUTBOX + 2)]
    left = T.Stream.put(loop_side, replies)
    assert left == replies[S.OUTBOX:]             # a full outbox: the server sends these itself
    big = (b"x" * (S.OUT_BYTES + 1), addr)
    st = S.Stream(shared.map, tx, ("127.0.0.1", 9), 3, 0, -1, 0.0, 1, T.ROW, 10)
    st._replies()
    assert [rx.recv(65536) for _ in range(S.OUTBOX)] == [d for d, _ in replies[:S.OUTBOX]]
    assert T.Stream.put(loop_side, [big, replies[0]]) == [big, replies[0]]   # order kept
    assert T.Stream.put(loop_side, [replies[1]]) == [] and shared.head[S.OUT_PUT] == S.OUTBOX + 1
    st._replies()
    assert rx.recv(65536) == replies[1][0]
