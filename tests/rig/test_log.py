"""The rig's sample log (rig/log.py, issue 20.3, 20.8): a file or link planted under its
predictable name is never opened or truncated; a log that cannot be written (a full disk) is an
error naming the log, not a bare `File too large`."""
import os

import pytest

from rig import log as rig_log


def test_a_link_planted_under_the_logs_name_is_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "rig-20260101T000000-1-1.csv").symlink_to(victim)
    path, fh = rig_log._create(logs, "rig-20260101T000000-1-1")
    fh.write("k\n")
    fh.close()
    assert victim.read_text() == "precious\n"  # not truncated, not written
    assert path.name.startswith("rig-20260101T000000-1-1-") and path.read_text() == "k\n"
    assert os.path.islink(logs / "rig-20260101T000000-1-1.csv")


def test_a_full_log_disk_is_an_error_naming_the_log(tmp_path):
    log = rig_log.SampleLog(tmp_path)
    path = log.start(["pmp rig: sim"])
    log.fh.close()
    log.fh = open("/dev/full", "w", encoding="utf-8")  # every flush: ENOSPC, as a full disk
    with pytest.raises(rig_log.LogError) as e:
        log.event(0, 0.0, 0.0, "start")
    assert e.value.filename == str(path) and "No space left on device" in str(e.value)
    assert "the rig's sample log" in str(e.value)
    log.sample(1, 0.0, 0.0, 0.0)  # later samples: not logged, no second error
    log.close()
