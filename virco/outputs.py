"""Every file and folder virco writes: checked first, replaced atomically, only when its own.

The rules (``docs/outputs.md`` explains them for users):

* **Folders** (``generate --out``, ``build --out``) carry a record, :data:`RECORD`, listing every
  file virco wrote into them with its size and SHA-256. An existing folder is replaced only if
  every entry in it is a file of the record with the recorded bytes (files the record lists may
  be missing), or if it is empty. Anything else -- a file the record does not list, a modified
  file, a link, a folder without files of the record, no record at all -- is refused, naming the
  first such entry.
* **Files** (``--csv``, ``--plot``, ``--json``, ``identify --out``) get a record
  beside them, ``.NAME.virco-owned.json``, holding the SHA-256 of what virco wrote. An existing
  file is replaced only if its bytes have a hash in that record, or with ``force``. A hash beside
  the file, not a signature inside it, because it works for every format (PNG, CSV, JSON, TOML)
  without changing what the file holds, and because a file the user edited after virco wrote it
  no longer matches: it is the user's now.
* **Atomic**: a folder is built complete in a temporary sibling and exchanged with the old one in
  one step (Linux ``renameat2(RENAME_EXCHANGE)``), so at every instant the path is the complete
  old folder or the complete new one. Where that call is missing (another OS, an old kernel or C
  library, a file system without it) the old folder is renamed aside first and the new one takes
  its name: for an instant the path is absent, the old folder complete beside it, and a run
  killed there has it restored by the next run. A file is written to a temporary sibling and
  renamed over the old one (``rename`` is atomic for files); its record accepts the old and the
  new hash while the rename happens.
* **One writer**: a claim holds ``fcntl.flock`` on a sibling lock file, ``.NAME.virco-lock``,
  from the checks before the work to the end. A second run on the same path is refused at once
  (:class:`OutputError`); the lock file is removed by its holder.
* **Leftovers** of a killed run (``.NAME.virco-tmp-*``, ``.NAME.virco-old-*``: only these names,
  only entries of this user, never followed through a link) are removed by the next run on the
  same path, under the lock, so never while their writer lives.
* **Paths** are checked before any work: not empty, not ``.`` or a folder the current folder is
  in, no link at the path itself, no component longer than the file system allows (with room for
  the temporary names), the parent a folder (missing folders are created for a folder output and
  removed again if nothing is written; a file output's folder must exist) in which this process
  can create files.

API: :func:`claim_folder` / :func:`claim_file` (context managers for commands that check first
and write at the end), :func:`replace_folder` / :func:`write_file` (one-shot), :func:`write_tree`
(files and their record into a new folder, e.g. inside a claimed temporary), and the checks
alone, :func:`check_folder` / :func:`check_file`.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import hashlib
import json
import os
import re
import secrets
import shutil
import stat
from pathlib import Path
from collections.abc import Iterator, Mapping

__all__ = ["OutputError", "RECORD", "FolderClaim", "FileClaim", "claim_folder", "claim_file",
           "replace_folder", "write_file", "write_tree", "check_folder", "check_file",
           "file_record_path", "atomic_exchange_available"]

#: The record inside every folder virco writes: each file's relative path, size and SHA-256.
RECORD = ".virco-owned.json"
#: Suffix of the record beside every file virco writes (``.NAME`` + this).
FILE_RECORD_SUFFIX = ".virco-owned.json"
_TMP = ".virco-tmp-"
_OLD = ".virco-old-"
_LOCK = ".virco-lock"
#: What a lock file virco made holds (a file at that name holding anything else is not virco's).
_LOCK_MARK = b"virco: lock of a run writing the output beside it (docs/outputs.md)\n"
_TOKEN = re.compile(r"\d+-[0-9a-f]{8}")
#: Longest name the temporaries add around an output's name (``.`` + NAME + the longest suffix
#: + a token of up to 20 digits, ``-`` and 8 hex digits, + the output's own suffix).
_OVERHEAD = 1 + len(FILE_RECORD_SUFFIX) + 30
#: A record larger than this is not one of virco's.
_MAX_RECORD_BYTES = 16 << 20


class OutputError(ValueError):
    """An output path virco must not, or cannot, write: the message names it and the rule."""


def _checkpoint(step: str) -> None:
    """Called before and after every rename and removal of a replacement (a no-op).

    Tests replace it to kill the process at each step and check what is left on disk.
    """


# -- atomic exchange ------------------------------------------------------------------------

_AT_FDCWD = -100
_RENAME_NOREPLACE = 1
_RENAME_EXCHANGE = 2


def _load_renameat2():
    try:
        # The process's own symbols, libc's among them: ctypes.util.find_library would run
        # ldconfig in a subprocess at every start of virco (~2.5 ms).
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    fn.restype = ctypes.c_int
    return fn


_renameat2 = _load_renameat2()


def atomic_exchange_available() -> bool:
    """Whether this C library has ``renameat2`` (the file system may still refuse it)."""
    return _renameat2 is not None


def _rename2(src: Path, dst: Path, flags: int) -> bool:
    """``renameat2(src, dst, flags)``; False when the system cannot (then use the fallback)."""
    if _renameat2 is None:
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(dst))


# -- hashing and records --------------------------------------------------------------------

def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_json(path: Path):
    """A small JSON file, or None if it is not one (too large, unreadable, not JSON)."""
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > _MAX_RECORD_BYTES:
            return None
        return json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None


def _folder_files(folder: Path) -> dict[str, dict]:
    """Every regular file under ``folder`` but the record: relative path -> size and hash."""
    files = {}
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        for name in sorted(names):
            p = Path(root, name)
            rel = p.relative_to(folder).as_posix()
            if rel == RECORD or not p.is_file() or p.is_symlink():
                continue
            files[rel] = {"bytes": p.stat().st_size, "sha256": _sha256_file(p)}
    return files


def _record_text(files: Mapping[str, dict]) -> str:
    doc = {"record": "files written by virco into this folder; see docs/outputs.md",
           "version": 1, "files": dict(sorted(files.items()))}
    return json.dumps(doc, indent=1, sort_keys=True) + "\n"


def _folder_record(folder: Path) -> dict | None:
    doc = _read_json(folder / RECORD)
    if not (isinstance(doc, dict) and doc.get("version") == 1
            and isinstance(doc.get("files"), dict)):
        return None
    files = doc["files"]
    if not all(isinstance(v, dict) and isinstance(v.get("sha256"), str)
               and isinstance(v.get("bytes"), int) for v in files.values()):
        return None
    return files


def _walk(folder: Path, rel: str = "") -> Iterator[tuple[str, os.stat_result]]:
    """Every entry under ``folder``, top-down, sorted by name, links not followed."""
    with os.scandir(folder / rel if rel else folder) as it:
        entries = sorted(it, key=lambda e: e.name)
    for e in entries:
        r = f"{rel}/{e.name}" if rel else e.name
        st = e.stat(follow_symlinks=False)
        yield r, st
        if stat.S_ISDIR(st.st_mode):
            yield from _walk(folder, r)


def _first_foreign(folder: Path) -> str | None:
    """Why ``folder`` is not provably virco's (naming its first such entry), or None.

    Stops at the first such entry, so a large foreign folder is not read through.
    """
    has_record = os.path.lexists(folder / RECORD)
    files = _folder_record(folder) if has_record else None
    if has_record and files is None:
        return f"{RECORD} is not a record virco wrote"
    prefixes: set[str] = set()
    for rel in files or ():
        parts = rel.split("/")[:-1]
        prefixes.update("/".join(parts[:k]) for k in range(1, len(parts) + 1))
    try:
        for rel, st in _walk(folder):
            if rel == RECORD:
                continue
            if files is None:
                return f"{rel} was not written by virco (the folder holds no {RECORD} record)"
            if stat.S_ISLNK(st.st_mode):
                return f"{rel} is a link virco did not make"
            if stat.S_ISDIR(st.st_mode):
                if rel not in prefixes:
                    return f"{rel}/ is a folder virco did not write"
                continue
            want = files.get(rel)
            if want is None or not stat.S_ISREG(st.st_mode):
                return f"{rel} was not written by virco (not in its {RECORD})"
            if st.st_size != want["bytes"] or _sha256_file(folder / rel) != want["sha256"]:
                return f"{rel} was modified after virco wrote it"
    except OSError as exc:
        return f"{exc.filename or folder} cannot be read to check it ({exc.strerror})"
    return None


def _is_lock_mark(fd: int) -> bool:
    """Whether the open file ``fd`` is a lock file virco made: this user's, holding its mark."""
    try:
        st = os.fstat(fd)
        return (stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid()
                and st.st_size == len(_LOCK_MARK) and os.pread(fd, len(_LOCK_MARK) + 1, 0)
                == _LOCK_MARK)
    except OSError:
        return False


def file_record_path(path: str | Path) -> Path:
    """Where the record of a file virco wrote lives: ``.NAME.virco-owned.json`` beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}{FILE_RECORD_SUFFIX}")


def _file_hashes(path: Path) -> list[str]:
    doc = _read_json(file_record_path(path))
    if not (isinstance(doc, dict) and doc.get("version") == 1 and doc.get("file") == path.name
            and isinstance(doc.get("sha256"), list)):
        return []
    return [h for h in doc["sha256"] if isinstance(h, str)]


def _file_record_text(name: str, hashes: list[str]) -> str:
    doc = {"record": "a file written by virco; see docs/outputs.md", "version": 1,
           "file": name, "sha256": hashes}
    return json.dumps(doc, indent=1, sort_keys=True) + "\n"


# -- path checks ----------------------------------------------------------------------------

def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def _check_path(path: str | Path, option: str) -> Path:
    """The rules every output path obeys; returns it absolute (links in the parent resolved)."""
    text = os.fspath(path)
    if not text or not text.strip():
        raise OutputError(f"{option} {text!r}: empty path")
    if "\0" in text:
        raise OutputError(f"{option} {text!r}: a path cannot hold a NUL character")
    p = Path(text)
    if p.name in ("", ".", "..") or text.rstrip("/") in ("", ".", ".."):
        raise OutputError(f"{option} {text}: names a folder by '.' or '..' or '/'; give the "
                          f"output its own name")
    if len(os.fsencode(text)) >= 4096:
        raise OutputError(f"{option} {text[:60]}...: path of {len(os.fsencode(text))} bytes; "
                          f"at most 4095")
    try:
        parent = Path(os.path.realpath(p.parent))
    except (OSError, ValueError) as exc:
        raise OutputError(f"{option} {text}: {exc}") from None
    full = parent / p.name
    try:
        cwd = Path(os.getcwd()).resolve()
    except OSError:
        cwd = None
    if cwd is not None and (full == cwd or full in cwd.parents):
        raise OutputError(f"{option} {text}: is the current folder or holds it; give the "
                          f"output its own name")
    limit = _name_max(parent if parent.is_dir() else Path("/"))
    # A file's temporaries end in its suffix too (``.NAME.virco-tmp-TOKEN.SUFFIX``).
    overhead = _OVERHEAD + len(os.fsencode(p.suffix))
    for part in p.parts:
        n = len(os.fsencode(part))
        if n > limit - (overhead if part == p.name else 0):
            raise OutputError(f"{option} {text[:60]}...: name {part[:40]!r}... is {n} bytes; at "
                              f"most {limit - overhead} for the output's name (its temporaries "
                              f"add {overhead}) and {limit} for a folder on the way")
    if os.path.islink(p):
        raise OutputError(f"{option} {text}: is a symbolic link (to {os.readlink(p)}); virco "
                          f"writes no output through or over a link: give the real path")
    return full


def _existing_ancestor(folder: Path, option: str, text: str) -> tuple[Path, list[Path]]:
    """The nearest existing ancestor of ``folder`` and the folders missing below it."""
    missing = []
    p = folder
    while not os.path.lexists(p):
        missing.append(p)
        p = p.parent
    if not p.is_dir():
        raise OutputError(f"{option} {text}: {p} is not a folder (a file is in the way)")
    return p, list(reversed(missing))


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


def _check_writable(folder: Path, option: str, text: str) -> None:
    if _read_only(folder):
        raise OutputError(f"{option} {text}: cannot write in {folder}: it is on a read-only "
                          f"file system")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {text}: cannot write in {folder}: permission denied")


def _folder_rules(path: str | Path, option: str) -> tuple[Path, list[Path]]:
    """The path rules of a folder output: its absolute path and the folders to create."""
    full = _check_path(path, option)
    text = os.fspath(path)
    top, missing = _existing_ancestor(full.parent, option, text)
    _check_writable(top, option, text)
    return full, missing


def _check_folder_contents(full: Path, option: str, text: str) -> None:
    if os.path.lexists(full):
        if not full.is_dir():
            raise OutputError(f"{option} {text}: exists and is not a folder; virco replaces "
                              f"only a folder it wrote")
        if os.path.ismount(full):
            raise OutputError(f"{option} {text}: is a mount point; virco puts a new folder in "
                              f"place by renaming, which a mount point cannot be: give a "
                              f"folder inside it")
        if not os.access(full, os.R_OK | os.X_OK):
            raise OutputError(f"{option} {text}: cannot read the folder to check it is "
                              f"virco's: permission denied")
        why = _first_foreign(full)
        if why is not None:
            raise OutputError(f"{option} {text}: refusing to replace it: {why}")


def check_folder(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` may receive a folder virco writes (no lock, nothing written).

    Raises
    ------
    OutputError
        Naming the option, the path and the rule broken (or the first entry not virco's).
    """
    full, _ = _folder_rules(path, option)
    _check_folder_contents(full, option, os.fspath(path))
    return full


def _file_parent_rules(full: Path, option: str, text: str) -> None:
    parent = full.parent
    if not os.path.lexists(parent):
        raise OutputError(f"{option} {text}: the folder {parent} does not exist")
    if not parent.is_dir():
        raise OutputError(f"{option} {text}: {parent} is not a folder")
    _check_writable(parent, option, text)


def _check_file_contents(full: Path, option: str, text: str, force: bool) -> None:
    if not os.path.lexists(full):
        return
    st = os.lstat(full)
    if stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{option} {text}: is a folder; give a file name")
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{option} {text}: exists and is not a regular file")
    if force:
        return
    hashes = _file_hashes(full)
    if not hashes:
        raise OutputError(f"{option} {text}: exists and virco did not write it (no record "
                          f"{file_record_path(full).name} beside it); give another name, or "
                          f"--force to replace it")
    try:
        ok = _sha256_file(full) in hashes
    except OSError as exc:
        raise OutputError(f"{option} {text}: cannot read it to check it is virco's: "
                          f"{exc.strerror}") from None
    if not ok:
        raise OutputError(f"{option} {text}: was modified after virco wrote it; give another "
                          f"name, or --force to replace it")


def check_file(path: str | Path, option: str, force: bool = False) -> Path:
    """Check that ``path`` may receive a file virco writes (no lock, nothing written).

    An existing file is accepted if its record says virco wrote these bytes, or with ``force``.
    """
    full = _check_path(path, option)
    _file_parent_rules(full, option, os.fspath(path))
    _check_file_contents(full, option, os.fspath(path), force)
    return full


# -- claims ---------------------------------------------------------------------------------

def _token() -> str:
    return f"{os.getpid()}-{secrets.token_hex(4)}"


class _Claim:
    """The lock on one output path, its temporaries, and the folders created for it; a context
    manager (the path is checked when made, locked and checked again on entry)."""

    def __init__(self, full: Path, option: str, text: str, created: list[Path]):
        self.path = full
        self.option = option
        self.text = text
        self._created = created
        self._temps: list[Path] = []
        self._lock_fd: int | None = None
        self._lock_owned = False
        self._existed = False
        self._lock_path = full.with_name(f".{full.name}{_LOCK}")
        self.committed = False

    def _open_lock(self) -> tuple[int, bool] | None:
        """The lock file, opened: (fd, whether this run created it); None if it vanished."""
        try:
            fd = os.open(self._lock_path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
                         | os.O_CLOEXEC, 0o644)
        except FileExistsError:
            pass
        except OSError as exc:
            raise OutputError(f"{self.option} {self.text}: cannot write in "
                              f"{self.path.parent}: {exc.strerror}") from None
        else:
            with contextlib.suppress(OSError):
                os.write(fd, _LOCK_MARK)
            return fd, True
        try:  # read only: a file virco did not make is never changed, and never removed
            fd = os.open(self._lock_path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK
                         | os.O_CLOEXEC)
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise OutputError(f"{self.option} {self.text}: cannot use the lock file "
                              f"{self._lock_path.name}: {exc.strerror} (not one virco made; "
                              f"move it away)") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise OutputError(f"{self.option} {self.text}: the lock file {self._lock_path.name} "
                              f"is not a regular file virco made; move it away")
        return fd, False

    def _lock(self) -> None:
        while True:
            opened = self._open_lock()
            if opened is None:
                continue
            fd, created = opened
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise OutputError(f"{self.option} {self.text}: another virco run is writing "
                                      f"it now; nothing done (wait for it, then run again)"
                                      ) from None
                raise OutputError(f"{self.option} {self.text}: cannot lock "
                                  f"{self._lock_path.name}: {exc.strerror}") from None
            # The holder before us may have removed the file between our open and our lock:
            # then we hold a lock on a name nobody else sees; take the current one instead.
            try:
                same = (os.stat(self._lock_path, follow_symlinks=False).st_ino
                        == os.fstat(fd).st_ino)
            except FileNotFoundError:
                same = False
            if same:
                self._lock_fd = fd
                # Removed at the end only if virco made it: this run, or a killed one (its mark).
                self._lock_owned = created or _is_lock_mark(fd)
                return
            os.close(fd)

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                if self._lock_owned and os.stat(self._lock_path, follow_symlinks=False
                                                ).st_ino == os.fstat(self._lock_fd).st_ino:
                    os.unlink(self._lock_path)
            os.close(self._lock_fd)
            self._lock_fd = None

    def _leftovers(self, kind: str) -> list[Path]:
        prefix = f".{self.path.name}{kind}"
        out: list[Path] = []
        try:
            names = os.listdir(self.path.parent)
        except OSError:
            return out
        uid = os.getuid()
        for name in names:
            if not name.startswith(prefix):
                continue
            token = name[len(prefix):]
            if not _TOKEN.fullmatch(token.split(".", 1)[0] if "." in token else token):
                continue
            p = self.path.parent / name
            with contextlib.suppress(OSError):
                if os.lstat(p).st_uid == uid:
                    out.append(p)
        return sorted(out)

    def _clean_leftovers(self) -> None:
        """Remove what a killed run on this path left (we hold the lock: its writer is gone)."""
        olds = self._leftovers(_OLD)
        if olds and not os.path.lexists(self.path):
            # Killed between the two renames of the fallback: the old folder is complete.
            newest = max(olds, key=lambda p: os.lstat(p).st_mtime_ns)
            os.rename(newest, self.path)
            olds.remove(newest)
        for p in self._leftovers(_TMP) + olds:
            _remove(p)

    def _temporary_name(self, suffix: str = "") -> Path:
        p = self.path.with_name(f".{self.path.name}{_TMP}{_token()}{suffix}")
        self._temps.append(p)
        return p

    def __enter__(self):
        """Make the missing folders, lock, clean a killed run's leftovers, check again."""
        if self._created:
            for d in self._created:
                try:
                    os.mkdir(d)
                except OSError as exc:
                    self._remove_created()
                    raise OutputError(f"{self.option} {self.text}: cannot create {d}: "
                                      f"{exc.strerror}") from None
        try:
            self._lock()
            self._clean_leftovers()
            self._recheck()
        except BaseException:
            self._unlock()
            self._remove_created()
            raise
        return self

    def _recheck(self) -> None:
        raise NotImplementedError

    def _remove_created(self) -> None:
        for d in reversed(self._created):
            with contextlib.suppress(OSError):
                os.rmdir(d)
        self._created = []

    def _remove_temporaries(self) -> None:
        """Remove the temporaries (the old output, once replaced). One that cannot be removed
        is left for the next run on the path (its leftovers), with a note: the output is
        written, and the command is not failed for it."""
        for p in list(self._temps):
            try:
                if os.path.lexists(p):
                    _remove(p)
                self._temps.remove(p)
            except OSError as exc:
                self._temps.remove(p)
                what = "the old output, now at" if self.committed else "the temporary"
                _note(f"{self.option} {self.text}: {what} {p.name} could not be removed "
                      f"({exc.strerror or exc}); the next virco run on {self.path.name} "
                      f"removes it")

    def __exit__(self, *exc) -> None:
        try:
            self._remove_temporaries()
        finally:
            self._unlock()
            if not self.committed:
                self._remove_created()


#: Errors of the disk, not of the path: named with the output (the system names no file).
_DISK_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EFBIG)


def _named_errors(method):
    """A claim's writing method whose disk errors (a full disk, a quota) name the output."""
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except OSError as exc:
            if isinstance(exc, OutputError) or exc.errno not in _DISK_ERRORS:
                raise
            kept = "" if self.committed else "; nothing of it was replaced"
            raise OutputError(f"{self.option} {self.text}: cannot write it in "
                              f"{self.path.parent}: {os.strerror(exc.errno)}{kept}") from None
    wrapper.__name__, wrapper.__doc__ = method.__name__, method.__doc__
    return wrapper


def _note(line: str) -> None:
    """One line on stderr about something left behind, not an error."""
    import sys

    with contextlib.suppress(OSError, ValueError):
        sys.stderr.write(f"virco: note: {line}\n")
        sys.stderr.flush()


def _remove(p: Path) -> None:
    st = os.lstat(p)
    if stat.S_ISDIR(st.st_mode):
        shutil.rmtree(p)
    else:
        os.unlink(p)


def _fsync_tree(folder: Path) -> None:
    for root, _dirs, names in os.walk(folder):
        for name in names:
            fd = os.open(Path(root, name), os.O_RDONLY | os.O_NOFOLLOW)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fd = os.open(root, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class FolderClaim(_Claim):
    """A folder output, checked and locked: make it in :meth:`temporary`, then :meth:`commit`."""

    def _recheck(self) -> None:
        # Under the lock (and with leftovers restored) the folder is what we will replace.
        _check_folder_contents(self.path, self.option, self.text)
        self._existed = os.path.lexists(self.path)

    def _changed(self, why: str) -> OutputError:
        return OutputError(f"{self.option} {self.text}: changed while this run worked, so "
                           f"nothing was replaced and nothing of it is lost: {why}")

    def _still_ours(self, folder: Path) -> str | None:
        """Why ``folder`` (the output, or the old output just moved away from its name) is no
        longer what this claim checked before the work, or None."""
        if not self._existed:
            return "it did not exist when the run began, and now it does"
        try:
            if not stat.S_ISDIR(os.lstat(folder).st_mode):
                return "it is no longer a folder"
        except OSError as exc:
            return f"it cannot be read ({exc.strerror})"
        return _first_foreign(folder)

    def temporary(self) -> Path:
        """A new, empty temporary folder beside the output (removed unless committed)."""
        p = self._temporary_name()
        os.mkdir(p, 0o755)
        return p

    @_named_errors
    def write(self, files: Mapping[str, str | bytes]) -> Path:
        """Write ``files`` (relative name -> text or bytes) as the new folder and commit it."""
        tmp = self.temporary()
        write_tree(tmp, files)
        return self.commit(tmp)

    @_named_errors
    def commit(self, tmp: Path) -> Path:
        """Record every file of ``tmp`` (a :meth:`temporary`) and put it in the output's place."""
        if tmp not in self._temps:
            raise ValueError(f"{tmp}: not a temporary of this claim")
        (tmp / RECORD).write_text(_record_text(_folder_files(tmp)), encoding="utf-8")
        os.chmod(tmp, 0o755)
        _fsync_tree(tmp)
        out = self.path
        # The check of the work's start, again: files may have been saved into the output while
        # the run worked. It is repeated on the old folder once it has left its name (an
        # exchange is undone, a move aside moved back), so that nothing written up to the
        # instant of the swap is lost.
        if os.path.lexists(out):
            why = self._still_ours(out)
            if why is not None:
                raise self._changed(why)
            if _renameat2 is not None:
                _checkpoint("exchange")
            if _rename2(tmp, out, _RENAME_EXCHANGE):
                _checkpoint("exchanged")
                # tmp now holds the old folder: removed below, with the other temporaries.
                why = self._still_ours(tmp)
                if why is not None:
                    _rename2(tmp, out, _RENAME_EXCHANGE)  # the old folder back, as it is now
                    raise self._changed(why)
            else:
                old = out.with_name(f".{out.name}{_OLD}{_token()}")
                _checkpoint("aside")
                os.rename(out, old)
                self._temps.append(old)
                _checkpoint("moved aside")
                why = self._still_ours(old)
                if why is not None:
                    if not _rename2(old, out, _RENAME_NOREPLACE):
                        os.rename(old, out)
                    self._temps.remove(old)
                    raise self._changed(why)
                os.rename(tmp, out)
                self._temps.remove(tmp)
                _checkpoint("renamed")
        else:  # absent now (removed meanwhile, if it was there): nothing of it to lose
            _checkpoint("rename")
            try:
                if not _rename2(tmp, out, _RENAME_NOREPLACE):
                    if os.path.lexists(out):
                        raise FileExistsError(errno.EEXIST, "File exists", str(out))
                    os.rename(tmp, out)
            except FileExistsError:
                raise self._changed("it did not exist when the run began, and now it does"
                                    ) from None
            self._temps.remove(tmp)
            _checkpoint("renamed")
        self.committed = True
        _fsync_dir(out.parent)
        self._remove_temporaries()
        _checkpoint("cleaned")
        return out


class FileClaim(_Claim):
    """A file output, checked and locked: write it with :meth:`write`, or make it at
    :meth:`temporary` (same suffix, e.g. for matplotlib) and :meth:`commit`."""

    def __init__(self, full, option, text, force: bool):
        super().__init__(full, option, text, [])
        self.force = force

    def _recheck(self) -> None:
        _check_file_contents(self.path, self.option, self.text, self.force)
        self._existed = os.path.lexists(self.path)

    def _still_ours(self, path: Path, hashes: list[str] | None) -> str | None:
        """Why the file at ``path`` (the output, or the old output just moved off its name) is
        no longer one this claim may replace, or None. ``hashes``: those of its record."""
        if not self._existed:
            return "it did not exist when the run began, and now it does"
        try:
            st = os.lstat(path)
        except OSError as exc:
            return f"it cannot be read ({exc.strerror})"
        if not stat.S_ISREG(st.st_mode):
            return "it is no longer a regular file"
        if self.force:
            return None
        try:
            ok = _sha256_file(path) in (hashes or [])
        except OSError as exc:
            return f"it cannot be read ({exc.strerror})"
        return None if ok else "it was modified after virco wrote it"

    def _changed(self, why: str) -> OutputError:
        return OutputError(f"{self.option} {self.text}: changed while this run worked, so it "
                           f"was not replaced and nothing of it is lost: {why}")

    def temporary(self) -> Path:
        """A path for the new file beside the output, ending in the output's suffix."""
        return self._temporary_name(self.path.suffix)

    @_named_errors
    def write(self, data: str | bytes, mode: int | None = None) -> Path:
        """Write ``data`` as the new file; with ``mode``, with exactly these permission bits
        (0o600 for a secret: the file never exists with wider ones), else the umask's."""
        tmp = self.temporary()
        raw = data.encode("utf-8") if isinstance(data, str) else data
        if mode is None:
            tmp.write_bytes(raw)
        else:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
                         | os.O_CLOEXEC, mode & 0o700)
            with os.fdopen(fd, "wb") as f:
                os.fchmod(f.fileno(), mode)
                f.write(raw)
        return self.commit(tmp)

    @_named_errors
    def commit(self, tmp: Path) -> Path:
        if tmp not in self._temps or not tmp.is_file():
            raise ValueError(f"{tmp}: not a finished temporary of this claim")
        out = self.path
        new = _sha256_file(tmp)
        record = file_record_path(out)
        hashes = _file_hashes(out)
        exists = os.path.lexists(out)
        if exists:  # the check of the work's start, again (see FolderClaim)
            why = self._still_ours(out, hashes)
            if why is not None:
                raise self._changed(why)
        old = _sha256_file(out) if exists else None
        try:
            old_record = record.read_bytes() if os.path.lexists(record) else None
        except OSError:
            old_record = None
        pending = self._temporary_name(".json")
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        # While the file is renamed, its record accepts the old bytes and the new ones.
        pending.write_text(_file_record_text(out.name, [new] + ([old] if old and old != new
                                                                   else [])), encoding="utf-8")
        _checkpoint("record")
        os.replace(pending, record)
        _checkpoint("rename")
        if exists and _rename2(tmp, out, _RENAME_EXCHANGE):
            # tmp holds the old file now: still the bytes checked above? Else put it back.
            if _sha256_file(tmp) != old or self._still_ours(tmp, hashes + [old]) is not None:
                _rename2(tmp, out, _RENAME_EXCHANGE)
                self._restore_record(record, old_record)
                raise self._changed("it was modified while this run replaced it")
        elif not exists:
            try:
                if not _rename2(tmp, out, _RENAME_NOREPLACE):
                    if os.path.lexists(out):
                        raise FileExistsError(errno.EEXIST, "File exists", str(out))
                    os.replace(tmp, out)
            except FileExistsError:
                self._restore_record(record, old_record)
                raise self._changed("it did not exist when the run began, and now it does"
                                    ) from None
            self._temps.remove(tmp)
        else:
            os.replace(tmp, out)
            self._temps.remove(tmp)
        _checkpoint("renamed")
        final = self._temporary_name(".json")
        final.write_text(_file_record_text(out.name, [new]), encoding="utf-8")
        os.replace(final, record)
        _fsync_dir(out.parent)
        self.committed = True
        self._remove_temporaries()  # the old file, after an exchange
        _checkpoint("cleaned")
        return out

    def _restore_record(self, record: Path, old_record: bytes | None) -> None:
        """The record beside the output as it was before this commit."""
        if old_record is None:
            with contextlib.suppress(OSError):
                os.unlink(record)
            return
        back = self._temporary_name(".json")
        back.write_bytes(old_record)
        os.replace(back, record)


def claim_folder(path: str | Path, option: str = "--out") -> FolderClaim:
    """Check ``path`` for a folder output, lock it, and clean a killed run's leftovers.

    Use it before the work starts; write in the block (``claim.write(files)``, or
    ``tmp = claim.temporary()`` ... ``claim.commit(tmp)``). Missing parent folders are made, and
    removed again if the block ends without a commit.

    Raises
    ------
    OutputError
        The path breaks a rule, is not virco's, or another run holds it.
    """
    full, missing = _folder_rules(path, option)
    return FolderClaim(full, option, os.fspath(path), missing)


def claim_file(path: str | Path, option: str, force: bool = False) -> FileClaim:
    """Check ``path`` for a file output and lock it; see :func:`claim_folder`."""
    full = _check_path(path, option)
    _file_parent_rules(full, option, os.fspath(path))
    return FileClaim(full, option, os.fspath(path), force)


def write_tree(folder: str | Path, files: Mapping[str, str | bytes]) -> Path:
    """Write ``files`` (relative path -> text, UTF-8, or bytes) and their record into ``folder``,
    a new or empty folder (typically a claimed temporary, or a folder inside one)."""
    folder = Path(folder)
    folder.mkdir(mode=0o755, exist_ok=True)
    for name, data in files.items():
        parts = Path(name).parts
        if not parts or Path(name).is_absolute() or ".." in parts or name == RECORD:
            raise ValueError(f"{name!r}: not a file name inside the folder")
        p = folder / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    (folder / RECORD).write_text(_record_text(_folder_files(folder)), encoding="utf-8")
    return folder


def replace_folder(path: str | Path, files: Mapping[str, str | bytes],
                   option: str = "--out") -> Path:
    """Write ``files`` as the folder ``path``, replacing it atomically if it is virco's."""
    with claim_folder(path, option) as claim:
        return claim.write(files)


def write_file(path: str | Path, data: str | bytes, option: str = "FILE",
               force: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically; an existing file only if virco wrote it (or
    ``force``)."""
    with claim_file(path, option, force) as claim:
        return claim.write(data)
