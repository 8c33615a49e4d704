"""Creating output files safely: never through a symbolic link, only under plain file names of
the output folder, whole files replaced in one step, and every write error raised as an
`OutputError` that names the file."""

from __future__ import annotations

import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

from ..core.errors import DiprError


class OutputError(DiprError, OSError):
    """An output that cannot be written: a link or a non-folder in the way, a full disk, no
    permission. The message names the file and says what was kept."""


def cannot_write(path, exc: OSError, kept: str = "") -> str:
    """'<path>: cannot write (<reason>)[; <kept>]' for an OSError."""
    reason = exc.strerror or str(exc)
    return f"{path}: cannot write ({reason})" + (f"; {kept}" if kept else "")


@contextmanager
def writing(path, kept: str = ""):
    """Raise an OSError inside the block as OutputError naming `path` (and what was kept)."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(cannot_write(path, exc, kept)) from None


def refuse_link(path: Path) -> Path:
    """`path`, or OutputError when it is a symbolic link (written through, it would put the
    output wherever the link points)."""
    if path.is_symlink():
        raise OutputError(
            f"{path} is a symbolic link (to {os.readlink(path)}); refusing to write "
            f"through it: remove it or choose another output folder"
        )
    return path


def no_follow(path, flags: int) -> int:
    """os.open(path, flags) that never follows a symbolic link at `path`."""
    return os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)


def write_atomic(path: str | os.PathLike, data: str | bytes) -> Path:
    """Write `data` to a new file next to `path` and rename it over `path` (a link there is
    replaced, never followed); on an error `path` keeps its previous content."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    return write_atomic_with(path, lambda f: f.write(raw))


def write_atomic_with(path: str | os.PathLike, write: Callable) -> Path:
    """write_atomic of what write(binary file) writes, e.g. torch.save: an OSError of the file
    is raised as OutputError even when `write` reports it as another exception."""
    path = Path(path)
    kept = "its previous content is kept" if path.exists() else "nothing was written"
    with writing(path, kept):
        fd, tmp = _new_temp(path)
        try:
            with os.fdopen(fd, "wb") as f:
                sink = _Sink(f)
                try:
                    write(sink)
                except Exception:
                    if sink.error is not None:
                        raise sink.error from None
                    raise
            os.replace(tmp, path)
        except BaseException:
            _remove_quietly(tmp)
            raise
    return path


class _Sink:
    """A binary file that remembers the OSError of a write that failed."""

    def __init__(self, f):
        self.f, self.error = f, None

    def write(self, data) -> int:
        try:
            return self.f.write(data)
        except OSError as exc:
            self.error = exc
            raise

    def flush(self) -> None:
        self.f.flush()


def _new_temp(path: Path) -> tuple[int, Path]:
    """(descriptor, path) of a new file '.<name>.<random>.tmp' next to `path` (O_EXCL: never an
    existing file or link; permissions as the umask allows, like any new output)."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            return no_follow(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name next to {path}")


def _remove_quietly(path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


class LineFile:
    """A text file written a whole line at a time (each line on disk when `write_line` returns):
    a line that cannot be written is cut off again, so that the file always ends with a
    complete line. New (truncated), or with `append` continued."""

    def __init__(
        self, path: str | os.PathLike, encoding: str = "utf-8", fsync: bool = False, append: bool = False
    ):
        self.path = refuse_link(Path(path))
        self.encoding, self.fsync = encoding, fsync
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | (0 if append else os.O_TRUNC)
        with writing(self.path):
            self._fd = no_follow(self.path, flags)
            self.size = os.fstat(self._fd).st_size  # bytes of complete lines
        self.lines = 0
        self._last = 0  # size of the last line

    def write_line(self, text: str) -> None:
        """Append `text` and a newline; OSError (the file as before) when that fails."""
        raw = (text + "\n").encode(self.encoding)
        data = memoryview(raw)
        try:
            while data:
                data = data[os.write(self._fd, data) :]
            if self.fsync:
                os.fsync(self._fd)
        except OSError:
            self._cut(self.size)
            raise
        self._last = len(raw)
        self.size += self._last
        self.lines += 1

    def undo_last(self) -> None:
        """Remove the line written last (once)."""
        if self._last:
            self.size -= self._last
            self.lines -= 1
            self._last = 0
            self._cut(self.size)

    def _cut(self, size: int) -> None:
        try:
            os.ftruncate(self._fd, size)
        except OSError:
            pass

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            with writing(self.path):
                os.close(fd)


class OutputFolder:
    """The output folder of a tool: files are created under plain names inside it only."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def path(self, name: str) -> Path:
        """root / name for a plain file name; OutputError for anything that would leave root."""
        if not name or name in (".", "..") or os.sep in name or "/" in name or "\0" in name:
            raise OutputError(f"{name!r}: not a plain file name inside {self.root}")
        return self.root / name

    def create(self) -> None:
        """Make the folder (and its parents); OutputError when that is not possible."""
        if self.root.exists() and not self.root.is_dir():
            raise OutputError(f"{self.root}: exists and is not a folder")
        with writing(self.root):
            self.root.mkdir(parents=True, exist_ok=True)

    def refuse_links(self, names) -> None:
        """OutputError for the first of `names` that is a symbolic link in the folder."""
        for name in names:
            refuse_link(self.path(name))

    def write_atomic(self, name: str, data: str | bytes) -> Path:
        """A whole file of the folder replaced in one step."""
        return write_atomic(self.path(name), data)
