"""engine.cluster.Starting: the client started in a thread while the caller plans; what it
started is shut down when the caller's body fails, and what the start raised comes out of
client() in the caller's thread."""
import os
import socket

import psutil
import pytest

from engine import cluster


def test_a_body_that_fails_leaves_no_cluster_and_the_warm_task_ran_first():
    with pytest.raises(ValueError, match="the plan failed"):
        with cluster.Starting(1, warm=(pow, 2, 10)) as st:
            c = st.client()
            assert len(c.scheduler_info()["workers"]) == 1
            assert st.warming.result(timeout=60) == 1024  # the first task the worker ran
            pids = list(c.run(os.getpid).values())
            assert len(pids) == 1 and psutil.pid_exists(pids[0])
            raise ValueError("the plan failed")
    assert c.status == "closed" and st.warming is None
    gone, alive = psutil.wait_procs([psutil.Process(pids[0])], timeout=10) if \
        psutil.pid_exists(pids[0]) else ([], [])
    assert not alive  # the worker's process ended with the cluster


def test_what_the_start_raised_comes_out_of_client_in_one_line():
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with cluster.Starting(scheduler=f"tcp://127.0.0.1:{port}") as st:
        with pytest.raises(OSError) as e:
            st.client()
    said = str(e.value)
    assert said.startswith(f"--scheduler tcp://127.0.0.1:{port}: cannot connect")
    assert "\n" not in said
