"""A run's files as one unit: `<name>.csv`, `<name>.mat` and the manifest `<name>.json` (the files
themselves are written by cosim/setfiles.py).

    <name>.csv    header `t,<signal>,...`, one row per sample (pyarrow's C CSV writer)
    <name>.mat    MATLAB 5: t, data (matrix), names (cell), signals.<fmu>.<var>, metadata, scenario
    <name>.json   metadata (scenario text, parameter values, FMU GUIDs, versions, ...) and `files`:
                  the name, size and SHA-256 of every data file of the set

How the set stays whole (docs/master.md, "Results"):
- One writer per output name: `.<name>.lock` in the folder (flock, held from before the run to the
  last file); a second run of the same name fails at once, before it starts.
- The old manifest is removed first, the data files are each written to a temp file and renamed
  into place, and the manifest is written last. A set killed half-way has no manifest, or one
  whose digests do not match: `read_set` (Result.load, `check`) refuses both.
- Temp files that a killed run left behind are removed by the next run of that name.
A run stopped early is the set `<name>.incomplete.*` (metadata complete = false).
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import itertools
import json
import os
import re
import stat
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from fmus.pmp_model.files import (StagedFiles, WriteError, check_output_dir, special_kind,
                                  write_text_atomic)

from .errors import FMUError
from .setfiles import _write_file, file_digest, jsonable, mat_name_problem, write_problems

FORMATS = ("csv", "mat")
INCOMPLETE = ".incomplete"
UNSAVED = ".unsaved"  # the samples of a run whose set could not be written (a full disk)


class OutputError(ValueError):
    """An output folder or result set that cannot be written or trusted: one line naming it."""


def safe_name(name):
    """The file-safe form of a scenario name: runs of characters other than letters, digits and
    `_ . -` become `_`."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("._") or "run"


# --- before the run -------------------------------------------------------------------------------

def check_out_dir(out_dir, stem=None, formats=FORMATS) -> Path:
    """Before a run: the output folder is, or can be made as, a writable folder, and no file of
    the set `stem` is a folder (fmus.pmp_model.files.check_output_dir); then the folder is made.
    Raises OutputError."""
    names = [f"{stem}{tag}.{ext}" for tag in ("", INCOMPLETE, UNSAVED)
             for ext in (*formats, "json")] \
        if stem is not None else ()
    try:
        p = check_output_dir(out_dir, names)
        p.mkdir(parents=True, exist_ok=True)
    except ValueError as e:
        raise OutputError(str(e)) from None
    except OSError as e:
        raise OutputError(f"{out_dir}: cannot make this folder ({e.strerror or e})") from None
    return p


class SetLock:
    """The one writer of the set `stem` in `out_dir`: an flock on `.<stem>.lock`, which exists only
    while it is held (removed before the unlock; a writer that locked a file already removed
    retries on the new one, so no two ever hold the lock of one name)."""

    def __init__(self, out_dir, stem):
        self.out_dir, self.stem = Path(out_dir), stem
        self.path = self.out_dir / f".{stem}.lock"
        self.fd = None

    def __enter__(self):
        for _ in range(10):  # bounded: each retry means another writer just finished
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise OutputError(f"{self.out_dir / self.stem}: another run (pid {holder}) is "
                                  "writing this result set; wait for it to end or choose another "
                                  "output folder") from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        else:
            raise OutputError(f"{self.path}: could not be locked (it keeps being replaced)")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd
        remove_stale(self.out_dir, self.stem)
        return self

    def _open(self):
        """The lock file, never through a link (O_NOFOLLOW) and never a file with other names
        (a hard link to someone's file would get our PID written over its first bytes)."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
        except OSError as e:
            why = "is a link" if e.errno == errno.ELOOP else (e.strerror or str(e))
            raise OutputError(f"{self.path}: {why}; a result set's lock is a plain file this "
                              "project makes: remove it and run again") from None
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            os.close(fd)
            raise OutputError(f"{self.path}: is not a plain file of its own (a link or another "
                              "kind of file); a result set's lock is made by this project: "
                              "remove it and run again")
        return fd

    def __exit__(self, *exc):
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


@contextlib.contextmanager
def output_set(out_dir, stem, formats=FORMATS):
    """Before a run: check the folder (check_out_dir) and take the set's lock; yields the folder.
    A folder made here and left empty (a run that never started) is removed again."""
    made = not Path(out_dir).exists()
    out = check_out_dir(out_dir, stem, formats)
    try:
        with SetLock(out, stem):
            yield out
    finally:
        if made:
            with contextlib.suppress(OSError):
                out.rmdir()  # only if empty


def check_names(preview, name, out_dir, formats=FORMATS):
    """Before a run (nothing done yet): OutputError if its .mat would refuse a field name.
    preview: () -> the run with no samples (Result.empty), named and described as the run will
    be; made only when a .mat is to be written (the CLI's engine call has no out_dir)."""
    if out_dir is not None and "mat" in formats:
        why = mat_name_problem(preview(), Path(out_dir) / f"{safe_name(name)}.mat")
        if why:
            raise OutputError(f"{why}; nothing was run")


def run_into_set(run, name, out_dir, formats=FORMATS):
    """`run()` -> Result, with the set `name` in out_dir checked and locked first (output_set),
    then written there. A run stopped by an FMU error or a signal (the exception carries
    `.result`) writes the samples so far as the incomplete set and re-raises."""
    stem = safe_name(name)
    with output_set(out_dir, stem, formats) as out:
        try:
            res = run()
        except (FMUError, KeyboardInterrupt) as e:
            partial = getattr(e, "result", None)
            if partial is not None:  # a run that never started has nothing to write
                partial.paths = write_set(partial, out, formats, stem, lock=False)
                print(f"[cosim] {name}: run stopped; {partial.n} samples written to "
                      f"{partial.paths['json']} (marked incomplete)", file=sys.stderr)
            raise
        res.paths = write_set(res, out, formats, stem, lock=False)
    return res


def remove_stale(out_dir, stem):
    """Temp files of earlier, killed writers of this set (atomic_open's `.<file>.<8>.tmp`)."""
    pattern = re.compile(rf"^\.{re.escape(stem)}(\.incomplete|\.unsaved)?\.(csv|mat|json)\.[^.]+"
                         r"\.tmp$")
    removed = []
    for f in Path(out_dir).iterdir():
        if pattern.match(f.name):
            f.unlink(missing_ok=True)
            removed.append(f)
    return removed


# --- writing --------------------------------------------------------------------------------------

def write_set(result, out_dir, formats=FORMATS, name=None, lock=True):
    """Write the set <name>[.incomplete].{csv,mat,json} (lock=False: the caller holds SetLock);
    returns {format: path}."""
    unknown = set(formats) - {*FORMATS, "json"}
    if unknown:
        raise ValueError(f"unknown result formats {sorted(unknown)} (accepted: csv, mat)")
    stem = safe_name(name or result.scenario.name)
    out_dir = check_out_dir(out_dir, stem, formats)
    with SetLock(out_dir, stem) if lock else contextlib.nullcontext():
        return _write_set(result, out_dir, formats, stem)


def _write_set(result, out_dir, formats, stem):
    """Stage every file of the set (files.StagedFiles), then switch: the data files, the
    manifest last. A file that cannot be written (refused before its first byte by
    write_problems, or failing midway: a full disk, `ulimit -f`) leaves the earlier set as it
    was; the files that were written become the set `<stem>.unsaved.*` and WriteError names
    both."""
    tag = "" if result.complete else INCOMPLETE
    names = {fmt: f"{stem}{tag}.{fmt}" for fmt in FORMATS if fmt in formats}
    manifest = f"{stem}{tag}.json"
    failed = write_problems(result, out_dir, names)
    files = {}
    with StagedFiles(out_dir) as st:
        # the .mat is written beside the CSV, on a thread of its own: both spend their time
        # outside the GIL (pyarrow's formatting, file writes, hashing), so the set costs about
        # the CSV alone
        with ThreadPoolExecutor(1) as pool:
            mat = (pool.submit(_write_file, "mat", result, st, names["mat"])
                   if "mat" in names and "mat" not in failed else None)
            if "csv" in names and "csv" not in failed:
                try:
                    files["csv"] = _write_file("csv", result, st, names["csv"])
                except (OSError, ValueError) as e:
                    failed["csv"] = _why(out_dir / names["csv"], e)
            try:
                if mat is not None:
                    files["mat"] = mat.result()
            except (OSError, ValueError) as e:
                failed["mat"] = _why(out_dir / names["mat"], e)
        meta = dict(result.metadata, files=files)
        if not failed:
            try:
                with st.open(manifest, "w", encoding="utf-8") as f:
                    f.write(json.dumps(jsonable(meta), indent=1))
            except (OSError, ValueError) as e:
                failed["json"] = _why(out_dir / manifest, e)
        if failed:
            raise WriteError(_unsaved(st, result, files, stem, tag, failed, out_dir))
        st.commit([*names.values(), manifest])  # the manifest last: the switch
    paths = {fmt: out_dir / names[fmt] for fmt in names}
    paths["json"] = out_dir / manifest
    for fmt in FORMATS:
        if fmt not in formats:  # an older run's file would pass for this run's
            (out_dir / f"{stem}{tag}.{fmt}").unlink(missing_ok=True)
    if result.complete:  # a finished run supersedes an earlier interrupted or unsaved one
        for t, ext in itertools.product((INCOMPLETE, UNSAVED), ("json", *FORMATS)):
            (out_dir / f"{stem}{t}.{ext}").unlink(missing_ok=True)
    return paths


def _why(path, e):
    return f"{path}: {e.strerror}" if isinstance(e, OSError) and e.strerror else f"{path}: {e}"


def _unsaved(st, result, files, stem, tag, failed, out_dir):
    """After a failed write: the data files written (complete temps) become `<stem>.unsaved.*`
    with a manifest of their own (complete = false), so that the samples stay loadable; the
    earlier set is untouched. Returns the error's text."""
    first = next(iter(failed.values()))
    earlier = out_dir / f"{stem}{tag}.json"
    text = "; ".join(failed.values()) + "; " + (
        f"the earlier set {earlier} is kept as it was; " if earlier.exists() else "")
    kept = {fmt: e for fmt, e in files.items() if e["name"] in st.temps}
    if not kept:
        return text + "the new samples could not be kept (no file of the set was written)"
    renamed = {f"{stem}{tag}.{fmt}": f"{stem}{UNSAVED}.{fmt}" for fmt in kept}
    entries = {fmt: dict(e, name=renamed[e["name"]]) for fmt, e in kept.items()}
    meta = dict(result.metadata, files=entries, complete=False,
                stopped=f"write failed: {first}")
    try:
        st.commit(list(renamed), rename=renamed)
        write_text_atomic(out_dir / f"{stem}{UNSAVED}.json", json.dumps(jsonable(meta), indent=1))
    except (OSError, ValueError) as e:
        return text + f"the new samples could not be kept either ({_why(out_dir, e)})"
    return text + (f"the new samples are in {out_dir / f'{stem}{UNSAVED}.json'} "
                   f"({', '.join(kept)}; marked incomplete)")


# --- reading --------------------------------------------------------------------------------------

def manifest_of(path) -> Path:
    """The manifest of the set that `path` (any of its files, or <folder>/<name>) belongs to."""
    p = Path(path)
    if p.suffix in (".csv", ".mat", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".json")


def read_set(path, load_data=True):
    """(metadata, names, data) of a result set whose files match its manifest; OutputError if
    the manifest is missing or any file differs from it (a mixed or half-written set)."""
    manifest = manifest_of(path)
    if special_kind(manifest) is not None:  # a FIFO would block the reader for ever
        raise OutputError(f"{manifest}: is {special_kind(manifest)}, not a result manifest")
    try:
        meta = json.loads(manifest.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise OutputError(f"{manifest}: missing: not a complete result set (a run may have been "
                          "killed while writing it)") from None
    except (OSError, ValueError) as e:
        raise OutputError(f"{manifest}: not a readable result manifest ({e})") from None
    files = meta.get("files")
    if not isinstance(files, dict) or not files:
        raise OutputError(f"{manifest}: names no files (not a result set of this version)")
    for fmt, entry in files.items():
        if not (isinstance(entry, dict) and isinstance(entry.get("name"), str)
                and {"bytes", "sha256"} <= entry.keys()):
            raise OutputError(f"{manifest}: files.{fmt}: expected {{name, bytes, sha256}}, got "
                              f"{entry!r} (not a result manifest of this version)")
        name = entry["name"]
        if Path(name).name != name or name in ("", ".", ".."):  # no path out of the folder
            raise OutputError(f"{manifest}: files.{fmt}: {name!r}: names a file outside its "
                              "folder (a set's files are plain names beside it): the set is "
                              "refused")
        f = manifest.parent / name
        if special_kind(f) is not None:
            raise OutputError(f"{f}: is {special_kind(f)}, not a regular file: the set is refused")
        if not f.is_file():
            raise OutputError(f"{f}: missing from the set {manifest.name} lists")
        if file_digest(f) != {"bytes": entry["bytes"], "sha256": entry["sha256"]}:
            raise OutputError(f"{f}: does not match {manifest.name} (another run's file, or "
                              "changed since): the set is refused")
    if not load_data:
        return meta, meta.get("signals", []), None
    names = list(meta["signals"])
    if "mat" in files:
        from scipy.io import loadmat  # why here: scipy.io is only needed for .mat input
        data = loadmat(manifest.parent / files["mat"]["name"], variable_names=["data"])["data"]
        data = data.reshape(-1, len(names))
    else:
        data = np.loadtxt(manifest.parent / files["csv"]["name"], delimiter=",", skiprows=1,
                          ndmin=2)[:, 1:]
    return meta, names, np.ascontiguousarray(data, dtype=float)
