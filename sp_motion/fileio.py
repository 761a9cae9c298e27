"""Reading and writing files safely: UTF-8 text with one-line errors, atomic writes.

Every file the library writes (plans, CSV, grasps, HTML, plots, checkpoints, scenes, reports,
configs) goes through :func:`atomic_path` / :func:`atomic_write`: the data is written to a
temporary file in the destination's directory, flushed and ``fsync``-ed, then renamed over the
destination (``os.replace`` is atomic on POSIX within one file system). A write that fails —
disk full, permission denied, a bad directory, an exception or a SIGKILL half-way — leaves the
previous file untouched (at worst a stale ``.NAME.*.tmp`` beside it after a SIGKILL) and, short
of SIGKILL, raises :class:`~sp_motion.errors.OutputError` naming the file. A destination that
exists and is not a regular file (``/dev/stdout``, a FIFO) is written through, not replaced.

Written by hand because neither the standard library nor our dependencies offer an atomic
replace that also fsyncs the directory and maps OS errors to one line naming the file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .errors import InputError, OutputError


def _os_reason(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on a clean exit it replaces ``path`` atomically.

    The caller writes the whole file to the yielded path (e.g. ``torch.save(obj, tmp)``).
    The temporary name ends in ``<suffix>.tmp`` (``suffix`` default: the destination's), so a
    writer that infers the format from the extension needs it given explicitly (or render to
    bytes and use :func:`atomic_write`). On any exception the temporary file is removed,
    ``path`` is left as it was, and an ``OSError`` becomes an :class:`OutputError` naming it
    (an ``OutputError`` raised in the block passes through unchanged).
    """
    dest = Path(path)
    tmp = _begin(dest, suffix)
    if tmp is None:  # a device or FIFO (/dev/stdout, a pipe): written through, never renamed over
        with _write_through(dest):
            yield dest
        return
    try:
        yield tmp
        _seal(tmp, dest)
        _replace(tmp, dest)
    except OutputError:
        _unlink(tmp)
        raise
    except OSError as exc:
        _unlink(tmp)
        raise OutputError(f"{dest}: cannot write ({_os_reason(exc)})") from exc
    except BaseException:
        _unlink(tmp)
        raise


def check_output_folder(out_dir: str | os.PathLike, names, flag: str, what: str, *,
                        subfolder: str | None = None, subfolder_what: str = "") -> Path:
    """Refuse, before anything runs, a folder that cannot take the files ``names`` (``what`` in
    the message, e.g. "the trial files"), nor its ``subfolder`` (``subfolder_what``)."""
    from .errors import OutputError

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{flag} {out} is a file; give a folder for {what}")
    for name in names:
        check_output_path(out / name, flag, create_parents=True)
    if subfolder is not None:
        sub = out / subfolder
        if sub.exists() and not sub.is_dir():
            raise OutputError(f"{sub} is a file; {subfolder_what} go in that folder ({flag})")
    return out


def check_output_path(path: str | os.PathLike, flag: str | None = None, *,
                      create_parents: bool = False) -> Path:
    """Refuse, before anything is computed or written, an output path that cannot be written:
    a directory, a missing parent directory (with ``create_parents``: one that cannot be
    created), a parent that is not a directory or not writable. Raises :class:`OutputError`
    naming the path (and ``flag``, e.g. ``"--csv"``); returns it."""
    if not os.fspath(path):  # Path("") is ".": "error: .: is a directory" would puzzle
        raise OutputError(f"{flag or 'output path'}: empty path")
    dest = Path(path)
    what = f" ({flag})" if flag else ""
    if dest.is_dir():
        raise OutputError(f"{dest}: is a directory, not a file{what}")
    if dest.exists() and not dest.is_file():
        return dest  # a device or FIFO: written through
    parent = dest.parent if str(dest.parent) else Path(".")
    if create_parents:
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if not parent.exists():
        raise OutputError(f"{dest}: directory {parent} does not exist{what}")
    if not parent.is_dir():
        raise OutputError(f"{dest}: {parent} is not a directory{what}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{dest}: directory {parent} is not writable{what}")
    return dest


def ensure_parent(path: str | os.PathLike) -> Path:
    """Create the parent directories of ``path`` (for writers that always did); an OS error
    becomes an :class:`OutputError` naming ``path``. Returns ``Path(path)``."""
    dest = Path(path)
    parent = dest.parent
    if str(parent) and not parent.is_dir():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{dest}: cannot create directory {parent} ({_os_reason(exc)})") from exc
    return dest


class AtomicFiles:
    """Several output files that replace their destinations only once all of them are written.

    Use through :func:`atomic_files`. Every file is first written in full to a temporary file
    beside its destination and fsync-ed; only then are the destinations replaced, one
    ``os.replace`` each, in the order they were added. A failure while writing any of them
    (disk full, a bad path, an exception) replaces none. (The renames themselves are not one
    transaction: if a rename fails half-way, which takes the file system changing under us,
    the earlier destinations are already new.)
    """

    def __init__(self) -> None:
        self._pending: list[tuple[Path, Path]] = []

    @contextlib.contextmanager
    def path(self, path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
        """Like :func:`atomic_path`, but the replace waits for the whole group."""
        dest = Path(path)
        tmp = _begin(dest, suffix)
        if tmp is None:  # a device or FIFO: written through now
            with _write_through(dest):
                yield dest
            return
        entry = (dest, tmp)
        self._pending.append(entry)
        try:
            yield tmp
            _seal(tmp, dest)
        except BaseException as exc:
            self._pending.remove(entry)  # never commit a half-written file
            _unlink(tmp)
            if isinstance(exc, OSError) and not isinstance(exc, OutputError):
                raise OutputError(f"{dest}: cannot write ({_os_reason(exc)})") from exc
            raise

    def write(self, path: str | os.PathLike, data: str | bytes, *, encoding: str = "utf-8") -> Path:
        """Queue ``data`` (text as UTF-8, or bytes) for ``path``; returns ``Path(path)``."""
        raw = data.encode(encoding) if isinstance(data, str) else bytes(data)
        with self.path(path) as tmp:
            with open(tmp, "wb") as f:
                f.write(raw)
        return Path(path)

    def _commit(self) -> None:
        pending, self._pending = self._pending, []
        for i, (dest, tmp) in enumerate(pending):
            try:
                _replace(tmp, dest)
            except BaseException:
                for _, t in pending[i:]:
                    _unlink(t)
                raise

    def _abort(self) -> None:
        pending, self._pending = self._pending, []
        for _, tmp in pending:
            _unlink(tmp)


@contextlib.contextmanager
def atomic_files() -> Iterator[AtomicFiles]:
    """A group of atomic writes (see :class:`AtomicFiles`)::

        with atomic_files() as files:
            files.write("plan.json", json_text)
            files.write("plan.csv", csv_text)   # fails -> plan.json is not replaced either
    """
    group = AtomicFiles()
    try:
        yield group
    except BaseException:
        group._abort()
        raise
    group._commit()


def atomic_write(path: str | os.PathLike, data: str | bytes, *, encoding: str = "utf-8") -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically (see :func:`atomic_path`)."""
    raw = data.encode(encoding) if isinstance(data, str) else bytes(data)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(raw)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", *, encoding: str | None = "utf-8",
                newline: str | None = None) -> Iterator:
    """``open(path, mode)`` whose contents replace ``path`` atomically when the block ends
    without an exception (``mode`` "w" or "wb")."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp:
        if mode == "wb":
            f = open(tmp, "wb")
        else:
            f = open(tmp, "w", encoding=encoding, newline=newline)
        with f:
            yield f


def read_text(path: str | os.PathLike, what: str = "file") -> str:
    """The UTF-8 text of ``path``; an :class:`InputError` naming it when it is missing,
    unreadable or not UTF-8 (one line, with the offset of the first bad byte)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a directory, not a {what}") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read {what} ({_os_reason(exc)})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise InputError(f"{p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}, "
                         f"offset {exc.start}); save the {what} as UTF-8") from None


def atomic_imwrite(path: str | os.PathLike, img, params=None, files: AtomicFiles | None = None) -> Path:
    """``cv2.imwrite`` made atomic: encode in memory (the format from the extension, the same
    bytes as ``imwrite``), then :func:`atomic_write` (or ``files.write`` to join a group)."""
    import cv2

    dest = Path(path)
    try:
        ok, buf = cv2.imencode(dest.suffix or ".png", img, list(params or []))
    except cv2.error as exc:
        raise OutputError(f"{dest}: cannot encode the image ({str(exc).strip().splitlines()[-1]})") from exc
    if not ok:
        raise OutputError(f"{dest}: cannot encode the image as {dest.suffix or '.png'}")
    if files is not None:
        return files.write(dest, buf.tobytes())
    atomic_write(dest, buf.tobytes())
    return dest


def figure_bytes(fig, fmt: str = "png", **kwargs) -> bytes:
    """``fig.savefig`` into memory (the same bytes as saving to a file of that format)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, **kwargs)
    return buf.getvalue()


def atomic_savefig(fig, path: str | os.PathLike, files: AtomicFiles | None = None, **kwargs) -> Path:
    """``fig.savefig(path, **kwargs)`` made atomic (format from the extension, default png)."""
    dest = Path(path)
    data = figure_bytes(fig, dest.suffix[1:] or "png", **kwargs)
    if files is not None:
        return files.write(dest, data)
    atomic_write(dest, data)
    return dest


@contextlib.contextmanager
def _write_through(dest: Path) -> Iterator[None]:
    """OS errors while writing ``dest`` in place become an OutputError naming it."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(f"{dest}: cannot write ({_os_reason(exc)})") from exc


def _begin(dest: Path, suffix: str | None) -> Path | None:
    """Check ``dest`` and create its temporary file; None for a device/FIFO (write through)."""
    if dest.is_dir():
        raise OutputError(f"{dest}: is a directory, not a file")
    if dest.exists() and not dest.is_file():
        return None
    parent = dest.parent if str(dest.parent) else Path(".")
    if not parent.is_dir():
        if parent.exists():
            raise OutputError(f"{dest}: {parent} is not a directory")
        raise OutputError(f"{dest}: directory {parent} does not exist")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.",
                                        suffix=(suffix if suffix is not None else dest.suffix) + ".tmp",
                                        dir=parent)
    except OSError as exc:
        raise OutputError(f"{dest}: cannot write ({_os_reason(exc)})") from exc
    os.close(fd)
    return Path(tmp_name)


def _seal(tmp: Path, dest: Path) -> None:
    """fsync the written temporary file and give it the destination's permissions."""
    _fsync_file(tmp)
    os.chmod(tmp, _mode_for(dest))


def _replace(tmp: Path, dest: Path) -> None:
    try:
        os.replace(tmp, dest)
    except OSError as exc:
        _unlink(tmp)
        raise OutputError(f"{dest}: cannot write ({_os_reason(exc)})") from exc
    _fsync_dir(dest.parent if str(dest.parent) else Path("."))


def _mode_for(dest: Path) -> int:
    """Keep an existing file's permissions; new files get 0o666 minus the umask (like open())."""
    try:
        return dest.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    # the rename is durable only once the directory entry is: best effort (not every FS allows it)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _unlink(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()
