"""The ZOH discretisations of the model core kept on disk (fmus.pmp_model.linear.set_zoh_store):
every plant and controller construction discretises G by scipy.signal.cont2discrete, and
scipy.signal takes 1-2 s to import, which every `pmp run` paid before its first step (docs/scale.md,
"Start-up"). A discretisation computed once is a line of this store, under the engine's cache
folder, and later processes read it instead: the same floats (written as float.hex), no scipy.

The file is `zoh-<scipy version>-<digest of linear.py>.json` (another scipy may round
differently, and another linear.py may discretise differently, as another checkout sharing the
cache folder does: each its own file), {key: [bd, ad]} with key the repr of (num, den, dt). It holds at most MAX_ENTRIES (a sweep that
varies fn would otherwise rewrite a growing file per plant: beyond it, discretisations are not
kept); it is replaced atomically, merged with what another process wrote meanwhile. A file that
cannot be read or written is ignored: the store only saves time.
"""
from __future__ import annotations

import functools
import hashlib
import inspect
import json
from importlib.metadata import PackageNotFoundError, version

from fmus.pmp_model import linear
from fmus.pmp_model.files import write_text_atomic

from .loopgen import cache_dir

MAX_ENTRIES = 256


@functools.lru_cache(maxsize=None)
def file_name():
    """zoh-<scipy version>-<12 hex digits of linear.py's sha256>.json"""
    try:
        scipy = version("scipy")
    except PackageNotFoundError:
        scipy = "unknown"
    with open(inspect.getsourcefile(linear), "rb") as fh:
        digest = hashlib.sha256(fh.read()).hexdigest()[:12]
    return f"zoh-{scipy}-{digest}.json"


class ZohStore:
    """zoh's persistent memo (the get/put of linear.set_zoh_store) in one JSON file."""

    def __init__(self, path=None):
        self.path = path
        self._entries = None

    def _file(self):
        return self.path or cache_dir() / file_name()

    def _read(self):
        try:
            data = json.loads(self._file().read_text(encoding="utf-8"))
            return data if isinstance(data, dict) else {}
        except (OSError, ValueError):
            return {}

    def get(self, key):
        if self._entries is None:
            self._entries = self._read()
        hit = self._entries.get(repr(key))
        try:
            return [[float.fromhex(v) for v in part] for part in hit] if hit else None
        except (TypeError, ValueError):  # a damaged entry: computed again
            return None

    def put(self, key, bd, ad):
        entries = self._read()
        if len(entries) >= MAX_ENTRIES:
            return
        entries[repr(key)] = [[float(v).hex() for v in bd], [float(v).hex() for v in ad]]
        self._entries = entries
        try:
            path = self._file()
            path.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(path, json.dumps(entries))
        except (OSError, ValueError):  # ValueError: a cache folder others can write (loopgen)
            pass


def install(store=None):
    """The store for this process's discretisations (the default: the cache folder's file)."""
    linear.set_zoh_store(store if store is not None else ZohStore())
