"""The engine cache holds code the engine runs (loop modules, numba's pickled index and code):
it is made private (0700), and a folder others can write, a link or another user's folder is
refused in one line before anything is read from it (issue 20.3)."""
import os
import stat

import pytest

from engine import loopgen


def test_a_new_cache_is_private(tmp_path, monkeypatch):
    monkeypatch.setenv("PMP_ENGINE_CACHE", str(tmp_path / "mine" / "engine"))
    path = loopgen.cache_dir()
    assert stat.S_IMODE(path.stat().st_mode) == 0o700 & ~_umask()


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.parametrize("mode, said", [(0o777, "writable by group and others (mode 0777)"),
                                        (0o775, "writable by its group (mode 0775)")])
def test_a_cache_others_can_write_is_refused_before_any_code_runs(tmp_path, monkeypatch, mode,
                                                                  said):
    shared = tmp_path / "shared"
    (shared / "__pycache__").mkdir(parents=True)
    planted = tmp_path / "planted-ran"
    text = f"open({str(planted)!r}, 'w').close()\nloop = None\n"
    # whatever the key, every loop module there would run this: none is imported
    for name in ("loop_0.py", "__pycache__/x.nbi"):
        (shared / name).write_text(text)
    os.chmod(shared, mode)
    monkeypatch.setenv("PMP_ENGINE_CACHE", str(shared))
    with pytest.raises(loopgen.CacheError) as e:
        loopgen.compiled("def loop(buf, k0, k1):\n    return k1\n")
    msg = str(e.value)
    assert msg.startswith(f"PMP_ENGINE_CACHE={shared}: {shared}: the engine cache is {said}; ")
    assert "\n" not in msg and "chmod 700" in msg and not planted.exists()
    os.chmod(shared, 0o700)
    os.chmod(shared / "__pycache__", 0o777)  # numba's pickles live there
    with pytest.raises(loopgen.CacheError, match=r"__pycache__: the engine cache is writable"):
        loopgen.cache_dir()


def test_a_link_as_the_cache_is_refused(tmp_path, monkeypatch):
    (tmp_path / "real").mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(tmp_path / "real")
    monkeypatch.setenv("PMP_ENGINE_CACHE", str(tmp_path / "link"))
    with pytest.raises(loopgen.CacheError, match=r"link: the engine cache is a link; "):
        loopgen.cache_dir()
