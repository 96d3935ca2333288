"""Target mode's non-real-time half (docs/rig.md, "Target mode"): a process of its own that sends
the loop's samples to the master in blocks and writes them to the rig's sample log.

Why a process: a send to the master (a loopback UDP send runs the receive path and the master's
wake-up on the sender's CPU) and a formatted log row each cost the loop's core tens of µs at
unpredictable moments, and made the samples after a block late (docs/rig.md gives the figures).
In a thread they would hold the interpreter's lock against the loop. So the loop only stores
each sample's row in memory shared with this process (an anonymous memfd: no name in any folder)
and counts it; this process, on the other cores at normal priority, sends and logs what is
counted. Stdlib only (and the stdlib DCP codec), so that it starts in tens of ms.

The shared memory is HEADER int64 slots:

    0 done       samples the loop has stored        (the loop writes)
    1 finished   1: the loop ended; send and log the rest, then exit
    2 t0_ns      deadline 0 (CLOCK_MONOTONIC ns)    (the loop writes before sample 0)
    3 seq        the next DAT sequence number       (this process writes: the server takes it back)
    4 sent       samples sent                       (this process writes)
    5 logged     samples logged                     (this process writes)
    6 log_errno  the errno of a failed log write, 0 if none (the log stops; the sends go on)
    7 send_errors
    8 out_put    replies the loop has put in the outbox  (the loop writes)
    9 out_sent   replies sent                        (this process writes)
    10 alive     counts up at each look: the loop sees the process go on

then the outbox, OUTBOX slots of (length, IPv4 as int, port, OUT_BYTES bytes), then the rows
(ROW float64s a sample). The outbox: the master's PDUs that the loop handles every block (its
INF_state heartbeat, ...) are answered through it, because a UDP send from the loop's core cost
it 100 µs and more (the receive path and the master's wake-up: an IPI, on a VM an exit).

x86-64 keeps stores in order and loads in order, so a row written before `done` is counted is
whole when this process reads it after reading `done`.

    python -m rig.streamer MEMFD SOCKFD HOST PORT DATA_ID SEQ LOGFD LOG_T0 ROWS ROW BLOCK LOOP_CPU
"""
import mmap
import os
import signal
import socket
import struct
import sys
import time

from fmus.pmp_dcp import pdu as P

from .log import sample_line

HEADER = 11
DONE, FINISHED, T0, SEQ, SENT, LOGGED, LOG_ERRNO, SEND_ERRORS, OUT_PUT, OUT_SENT, ALIVE = range(HEADER)
OUTBOX, OUT_BYTES = 16, 1024   # the loop's replies not yet sent; bytes a reply (a DCP PDU: < 100)
SLOT = 3 * 8 + OUT_BYTES
PERIOD_S = 0.0005    # how often it looks: half a block of 10 samples at 10 kHz
FLUSH_ROWS = 1000    # the log is written this many rows at a time (and at the end)
OUT_AT = 8 * HEADER                      # the outbox's first slot
ROWS_AT = OUT_AT + OUTBOX * SLOT         # the first row (a multiple of 8)


def size(rows, row):
    """Bytes of the shared memory for `rows` samples of `row` floats."""
    return ROWS_AT + 8 * rows * row


class Stream:
    """This process's side: read the counted rows, send them in blocks, log them."""

    def __init__(self, mem, sock, addr, data_id, seq, log_fd, log_t0, rows, row, block):
        self.mem, self.sock, self.addr, self.data_id = mem, sock, addr, data_id
        self.head = memoryview(mem)[:8 * HEADER].cast("q")
        self.rows = memoryview(mem)[ROWS_AT:].cast("d")
        self.n, self.row, self.block = rows, row, block
        self.log_fd, self.log_t0 = log_fd, log_t0
        self.head[SEQ] = seq
        self.pending = []

    def run(self, parent):
        while True:
            finished = self.head[FINISHED]  # read before done: the rows of a finished loop are all counted
            done = self.head[DONE]
            self._send(done, finished)
            self._replies()
            self._log(done, finished)
            self.head[ALIVE] += 1
            if (finished and self.head[SENT] == done and self.head[LOGGED] == done
                    and self.head[OUT_SENT] == self.head[OUT_PUT]):
                return
            if os.getppid() != parent:  # the server is gone: what it counted is logged, then end
                self.head[FINISHED] = 1
                continue
            time.sleep(PERIOD_S)

    def _send(self, done, finished):
        sent, b, r = self.head[SENT], self.block, self.row
        while done - sent >= b or (finished and done > sent):
            m = min(b, done - sent)
            seq = self.head[SEQ]
            data = P.encode_dat(seq, self.data_id, ()) + self.rows[sent * r:(sent + m) * r].tobytes()
            try:
                self.sock.sendto(data, self.addr)
            except OSError:
                self.head[SEND_ERRORS] += 1
            self.head[SEQ] = (seq + 1) & 0xFFFF
            sent += m
            self.head[SENT] = sent

    def _replies(self):
        sent, put = self.head[OUT_SENT], self.head[OUT_PUT]
        while sent < put:
            at = OUT_AT + (sent % OUTBOX) * SLOT
            n, ip, port = struct.unpack_from("<qqq", self.mem, at)
            try:
                self.sock.sendto(self.mem[at + 24:at + 24 + n], (socket.inet_ntoa(struct.pack("!I", ip)), port))
            except OSError:
                self.head[SEND_ERRORS] += 1
            sent += 1
            self.head[OUT_SENT] = sent

    def _log(self, done, finished):
        logged, r = self.head[LOGGED], self.row
        if self.log_fd < 0 or self.head[LOG_ERRNO]:
            self.head[LOGGED] = done
            return
        t0 = self.head[T0] * 1e-9 - self.log_t0
        rows = self.rows
        for k in range(logged, done):  # the row: k, y[k+1], u[k], u applied, e, ym, kc, lateness, busy, start
            base = k * r
            wall = t0 + rows[base + 9] * 1e-9
            self.pending.append(sample_line(k, wall, rows[base + 2], rows[base + 3], rows[base + 1]))
        self.head[LOGGED] = done
        if len(self.pending) >= FLUSH_ROWS or (finished and self.pending):
            self._write()

    def _write(self):
        data = "".join(self.pending).encode()
        self.pending = []
        try:
            while data:
                data = data[os.write(self.log_fd, data):]
        except OSError as exc:
            self.head[LOG_ERRNO] = exc.errno or -1


def main(argv):
    (memfd, sockfd, host, port, data_id, seq, log_fd, log_t0, rows, row, block,
     loop_cpu) = argv
    memfd, sockfd, log_fd, loop_cpu = int(memfd), int(sockfd), int(log_fd), int(loop_cpu)
    others = os.sched_getaffinity(0) - {loop_cpu}
    if others:  # off the loop's core
        os.sched_setaffinity(0, others)
    mem = mmap.mmap(memfd, size(int(rows), int(row)))
    sock = socket.socket(fileno=sockfd)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the server says when it ends, not a Ctrl-C
    Stream(mem, sock, (host, int(port)), int(data_id), int(seq), log_fd, float(log_t0),
           int(rows), int(row), int(block)).run(os.getppid())


if __name__ == "__main__":
    main(sys.argv[1:])
