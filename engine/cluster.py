"""The Dask client of a sweep (docs/scale.md): a LocalCluster on loopback or an existing scheduler
(`client`, its address probed first: `probe_scheduler`), and `Starting`, which starts it in a
thread while the caller plans.
"""
from __future__ import annotations

import contextlib
import contextvars
import logging
import socket
import struct
import threading

WORKER_WAIT = 60.0  # s: how long a sweep waits for the first worker of an existing cluster
CONNECT_WAIT = 10.0  # s: how long an address may take to answer as a Dask scheduler


@contextlib.contextmanager
def client(workers=None, scheduler=None, worker_wait=WORKER_WAIT, say=None):
    """A Dask client: the given scheduler address, or a LocalCluster of `workers` processes (one
    thread each: numba and the FMUs hold the GIL; the nanny gives each one BLAS thread).

    Every wait on a remote end is bounded: the address must answer as a Dask scheduler within
    CONNECT_WAIT s (probe_scheduler; a plain HTTP server there used to hang the client for ever),
    and a cluster with no worker is said so (`say`) and given up after `worker_wait` s."""
    from dask.distributed import Client, LocalCluster  # why: dask loads only where sweeps run
    if scheduler:
        probe_scheduler(scheduler)
        with Client(scheduler, timeout=f"{CONNECT_WAIT:g}s") as c:
            if not c.scheduler_info().get("workers") and say is not None:
                say(f"the scheduler at {scheduler} has no worker yet; waiting up to "
                    f"{worker_wait:g} s for one (--worker-wait)")
            try:  # a cluster without workers would leave the sweep waiting for ever
                c.wait_for_workers(1, timeout=worker_wait)
            except TimeoutError:
                raise TimeoutError(f"no worker joined the scheduler at {scheduler} within "
                                   f"{worker_wait:g} s (start one: dask worker {scheduler})") from None
            yield c
        return
    import dask  # why: as above
    kw = {"n_workers": workers} if workers else {}
    # loopback only (issue 20.4): the scheduler, the workers and the scheduler's HTTP server
    # (health, metrics: dashboard_address, a free port) listen on 127.0.0.1, not the network;
    # no worker profiler: its stack sampling every 10 ms costs a fast sweep run a quarter of its
    # time (0.40 -> 0.30 ms), for a dashboard view this cluster does not serve
    with dask.config.set({"distributed.worker.profile.enabled": False}), \
            LocalCluster(threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address="127.0.0.1:0",
                         worker_dashboard_address=None, silence_logs=logging.ERROR, **kw) as lc, \
            Client(lc) as c:
        yield c


def probe_scheduler(address, timeout=None):
    """Raise OSError (one line) unless `address` (tcp://HOST:PORT) answers as a Dask scheduler
    within `timeout` s: a scheduler speaks first, a message of a few frames (8 bytes of length,
    8 of frame count); something else (an HTTP server waits for a request, SSH sends a banner)
    would leave dask's handshake waiting for ever. Other schemes (tls://) go to dask as given."""
    timeout = CONNECT_WAIT if timeout is None else timeout
    scheme, _, rest = str(address).rpartition("://")
    if scheme not in ("", "tcp"):
        return
    host, _, port = rest.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout) as sock:
            sock.settimeout(timeout)
            head = b""
            while len(head) < 16:
                got = sock.recv(16 - len(head))
                if not got:
                    break
                head += got
    except ValueError:
        raise OSError(f"--scheduler {address}: expected tcp://HOST:PORT") from None
    except socket.timeout:
        raise OSError(f"--scheduler {address}: no Dask scheduler answered within {timeout:g} s "
                      "(something listens there but says nothing: not a Dask scheduler?)") from None
    except OSError as e:
        raise OSError(f"--scheduler {address}: cannot connect ({e.strerror or e})") from None
    total, frames = struct.unpack("<QQ", head) if len(head) == 16 else (0, 0)
    if not (16 < total < 1 << 24 and 1 <= frames <= 64):
        raise OSError(f"--scheduler {address}: not a Dask scheduler (it answered "
                      f"{head[:16]!r}); start one with: dask scheduler")



class Starting:
    """`client(...)` started in a thread, so that a large sweep's plan (~1.4 s for 100,000 runs)
    and the cluster's start (~1 s: a worker process imports numpy, Dask and the engine) run at
    once; `warm` = (function, *args) is then submitted first (engine.sweep.warm: the worker loads
    numba and the loop while the client still plans). A context manager: its exit (or close())
    waits for the start and shuts the cluster down, so a plan that fails leaves nothing running.

        with Starting(workers, scheduler, worker_wait, say, warm=(sw.warm, sc, engine)) as st:
            runs = plan(...)
            rows = execute(st.client(), ...)
    """

    def __init__(self, workers=None, scheduler=None, worker_wait=WORKER_WAIT, say=None, warm=None):
        self._args, self._warm = (workers, scheduler, worker_wait, say), warm
        self._stack = contextlib.ExitStack()
        self._client = self._error = self.warming = None
        # entered and left in one context (a copy of the caller's): the Client's exit resets a
        # context variable that its entry set, which fails from another context
        self._context = contextvars.copy_context()
        self._thread = threading.Thread(target=self._context.run, args=(self._start,),
                                        name="pmp-sweep-client", daemon=True)

    def _start(self):
        try:
            self._client = self._stack.enter_context(client(*self._args))
            if self._warm is not None:  # kept: a released future's task may be dropped
                self.warming = self._client.submit(*self._warm, pure=False)
        except BaseException as e:  # noqa: BLE001 - raised in the caller's thread by client()
            self._error = e

    def __enter__(self):
        self._thread.start()
        return self

    def client(self):
        """The started client; what the start raised (OSError, TimeoutError), raised here."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._client

    def close(self):
        self._thread.join()
        self.warming = None
        self._context.run(self._stack.close)

    def __exit__(self, *exc):
        self.close()
        return False
