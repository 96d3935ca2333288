"""Files of the project: writing them so that a reader never sees half of one (the one
atomic-write idiom, atomic_open, and the one TOML writer, dumps_toml), and the one reader of a
parameter file's FMU tables (read_fmu_tables: the master's parameter_file, `pmp build
--parameters`, `pmp rig serve --parameters`; tomllib parses, one-line errors name the file).

Stdlib and numpy only, like the rest of the model core, so that every floor above may use it.
"""
import contextlib
import json
import os
import stat
import tempfile
import tomllib
from pathlib import Path

import numpy as np


def umask():
    """The process umask, read without changing it where the OS allows (os.umask would change it,
    for every thread, for a moment)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class WriteError(Exception):
    """A file that could not be written during the work (a full disk, a file-size limit, a
    refusal found before its first byte): one line naming the file. Its own exit status, not 2
    (bad input: nothing was run)."""
    exit_code = 74  # EX_IOERR of sysexits.h


SPECIAL = {stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a character device",
           stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket"}


def special_kind(path):
    """'a FIFO', 'a character device', ... for a path (followed through links) that exists and
    is neither a regular file nor a folder; None otherwise."""
    try:
        return SPECIAL.get(stat.S_IFMT(os.stat(path).st_mode))
    except OSError:
        return None


@contextlib.contextmanager
def atomic_open(path, mode="wb", encoding=None, newline=None, fsync=True):
    """Open a temp file beside `path` for writing; on a clean exit it is fsync'ed and renamed over
    `path` (os.replace), on an exception it is removed. The file gets the mode open() would give
    it (0o666 & ~umask), not mkstemp's 0600. fsync=False skips the fsync (a reader that checks a
    digest, as cosim's result sets do, catches a file that a power loss left short).

    A `path` that is a FIFO or a character device (`-o /dev/null`, `-o >(gzip)`) is written
    through, never renamed over; a block device or a socket is refused (ValueError).

        with atomic_open("params.toml", "w", encoding="utf-8") as fh:
            fh.write(text)
    """
    path = Path(path)
    kind = special_kind(path)
    if kind in ("a FIFO", "a character device"):
        with open(path, mode.replace("x", "w"), encoding=encoding, newline=newline) as f:
            yield f
        return
    if kind is not None:
        raise ValueError(f"{path}: is {kind}; a regular file (or a FIFO, /dev/null) is expected")
    # mkstemp: O_CREAT | O_EXCL, so a link planted under the temp name is never followed
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, encoding=encoding, newline=newline) as f:
            yield f
            f.flush()
            os.fchmod(f.fileno(), 0o666 & ~umask())
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


class StagedFiles:
    """Files of one folder that replace their earlier versions together: each is written under a
    temp name (`.<name>.<random>.tmp`, O_EXCL), and only when every one is complete does
    commit() rename them into place, in the order given (a manifest last). Until then the
    earlier files are untouched; on an exception (a full disk, a refusal) the temps go.

        with StagedFiles(folder) as st:
            with st.open("runs.csv", "w") as f: ...
            st.commit(["runs.csv", "summary.json"])
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.temps = {}  # name -> temp path, complete

    @contextlib.contextmanager
    def open(self, name, mode="wb", encoding=None, newline=None):
        target = self.folder / name
        kind = special_kind(target)
        if kind is not None:  # renamed over, it would be lost; written through, no set
            raise ValueError(f"{target}: is {kind}, not a regular file; remove it or choose "
                             "another output folder")
        fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=f".{name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, mode, encoding=encoding, newline=newline) as f:
                yield f
                f.flush()
                os.fchmod(f.fileno(), 0o666 & ~umask())
        except BaseException as e:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            if isinstance(e, OSError) and e.filename is None:
                e.filename = str(target)  # a write's error names no file: this one failed
            raise
        self.temps[name] = Path(tmp)

    def path(self, name):
        """Where the complete temp of `name` is now (to read it back, e.g. for a digest)."""
        return self.temps[name]

    def commit(self, order=None, rename=None):
        """Rename every temp into place (`order` first, in that order; `rename` maps a name to
        another final name); returns {name: final path}."""
        rename = rename or {}
        names = [*(order or ()), *(n for n in self.temps if n not in (order or ()))]
        done = {}
        for name in names:
            if name in self.temps:
                final = self.folder / rename.get(name, name)
                os.replace(self.temps.pop(name), final)
                done[name] = final
        return done

    def abort(self):
        for tmp in self.temps.values():
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        self.temps.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.abort()  # what commit() did not rename


def write_text_atomic(path, text, encoding="utf-8"):
    """Replace `path` by `text` in one step (see atomic_open); returns the path."""
    with atomic_open(path, "w", encoding=encoding) as fh:
        fh.write(text)
    return Path(path)


# ---- TOML ------------------------------------------------------------------------------------
def _toml_key(k):
    k = str(k)
    if k and all(c.isascii() and c.isalnum() or c in "_-" for c in k):  # TOML's bare keys: ASCII
        return k
    return _toml_string(k)


def _toml_string(s):
    """A TOML basic string: JSON's escapes are TOML's, and DEL, which JSON leaves bare and TOML
    refuses there, escaped too."""
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))  # repr round-trips; inf, -inf and nan are TOML too
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"TOML writer: cannot write {type(v).__name__} value {v!r}")


def dumps_toml(tables, header=None, top=None):
    """{table: {key: value}} as TOML text: scalars, strings and flat arrays, which is all the
    project's parameter, gains and scenario files hold; a dict value is a nested table. `top` holds keys before any table;
    `header` becomes comment lines at the start."""
    out = []
    if header:
        out += [f"# {line}" if line else "#" for line in header.splitlines()]
        out.append("")
    if top:
        out += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in top.items()]
        out.append("")
    for name, table in tables.items():
        _toml_table(out, [name], table)
    return "\n".join(out)


def _toml_table(out, names, table):
    """[a.b] with the scalars of `table`, then each dict value as a nested table [a.b.key]."""
    out.append("[" + ".".join(_toml_key(n) for n in names) + "]")
    for k, v in table.items():
        if not isinstance(v, dict):
            out.append(f"{_toml_key(k)} = {_toml_value(v)}")
    out.append("")
    for k, v in table.items():
        if isinstance(v, dict):
            _toml_table(out, [*names, k], v)


# ---- output paths, checked before any work starts ------------------------------------------------
def _probe_writable(folder, target):
    """Create and remove a temp file in `folder`: the one test that also holds for root and for
    read-only mounts (os.access does not)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".pmp-write-test-")
    except OSError as exc:
        raise ValueError(f"{target}: cannot write in {folder} ({exc.strerror})") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_dir(path, names=()):
    """Raise ValueError (one line naming the path) unless `path` is, or can be made as, a writable
    folder whose result files `names` are not folders. Creates nothing; returns Path(path)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p}: is a file; an output folder is expected")
    existing = p
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{p}: cannot make this folder: {existing} is a file")
    _probe_writable(existing, p)
    for name in names:
        if (p / name).is_dir():
            raise ValueError(f"{p / name}: is a folder; the result file {name} is written there")
        kind = special_kind(p / name)
        if kind is not None:  # a set's file is renamed into place: never over a device or FIFO
            raise ValueError(f"{p / name}: is {kind}, not a regular file; the result file "
                             f"{name} is written there (remove it or choose another folder)")
    return p


def check_output_file(path):
    """Raise ValueError (one line) unless `path` can be written as a file: not a folder, not
    under a file, in a writable folder. Creates nothing; returns Path(path)."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{p}: is a folder; an output file is expected")
    kind = special_kind(p)
    if kind in ("a FIFO", "a character device"):
        return p  # written through (atomic_open): `-o /dev/null` discards
    if kind is not None:
        raise ValueError(f"{p}: is {kind}; a regular file (or a FIFO, /dev/null) is expected")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{p}: cannot write it: {parent} is a file")
            break
    _probe_writable(parent, p)
    return p


# ---- parameter files: the one reader of their FMU tables ------------------------------------------
def read_fmu_tables(path, names=None, require="all"):
    """{table: {name: value}}: the scalars of a parameter file's tables (the file `pmp identify`
    writes, whose [plant] and [controller] hold FMU parameter values; a gains file's [<mode>];
    docs/identification.md "Metrics and the parameter file", docs/master.md "Parameter files").
    Arrays (ARX coefficients) and
    nested tables ([plant.fit], [p_only.tuning]: figures) describe, they set nothing: skipped.
    What a value must be is the caller's to check (it knows the FMU).

    names: the tables to read (None: every top-level table); require: "all" of them must be in
    the file, or "any" one. ValueError, one line naming the file: no such file, unreadable, not
    UTF-8 TOML, or lacking a table (the line names the tables the file has)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a folder; a TOML parameter file is expected") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    wanted = list(tables) if names is None else list(names)
    missing = [n for n in wanted if n not in tables]
    if missing and (require == "all" or len(missing) == len(wanted)):
        which = missing[:1] if require == "all" else missing
        raise ValueError(f"{path}: has no table {' or '.join(f'[{n}]' for n in which)} "
                         f"(tables: {', '.join(tables) or 'none'})")
    return {n: {k: v for k, v in tables[n].items() if not isinstance(v, (list, dict))}
            for n in wanted if n in tables}
