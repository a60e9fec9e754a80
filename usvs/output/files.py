"""The run folder: where a run writes, owned by one run at a time, every artefact written atomically.

Two ways to name it (docs/design.md, run contract):

- `new_run_folder(root, scene)`: a new folder ``root/<scene>/<YYYYmmdd-HHMMSS>-<n>/`` made by an exclusive
  ``mkdir`` (two runs started in the same second get different ``n``); ``root/<scene>/latest`` is a small
  text file naming the newest (`write_latest`), never a symlink.
- `RunFolder.claim(path)`: an explicit folder (``--out``), created if needed. The previous run's artefacts
  (`ARTEFACTS` and their temp files) are removed at once, so nothing of an older run survives to sit beside
  this one's outputs.

Either way the run holds an exclusive lock (`LOCK_NAME`, ``fcntl.flock``) on the folder for its whole
life: a second run into the same folder is refused with `FolderBusy`. Artefacts are written to
``<stem>.tmp<suffix>`` (`temp_name`) in the same folder, created with ``O_EXCL | O_NOFOLLOW`` (a planted
symlink is never followed), fsynced and renamed over ``<name>`` with ``os.replace`` (which replaces a
planted symlink, never its target). All operations are relative to the folder's file descriptor, opened once.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import time
from pathlib import Path

from usvs.errors import UsvsError

ARTEFACTS = ("summary.json", "recording.rrd", "figure.png")
"""Files a run writes into its folder (the run contract)."""
LOCK_NAME = ".usvs-run.lock"
LATEST = "latest"
TEMP_SUFFIX = ".tmp"
MAX_RUNS_PER_SECOND = 10_000

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC
_NEW_FILE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC


class OutputError(UsvsError):
    """An output folder or file that cannot be used; the message is one line naming the path."""


class FolderBusy(OutputError):
    """Another run holds the folder's lock."""


def _reason(err: OSError) -> str:
    return err.strerror or str(err)


def _folder_error(path: Path, err: OSError) -> OutputError:
    if err.errno == errno.EEXIST or err.errno == errno.ENOTDIR:
        return OutputError(f"{path}: cannot be an output folder: a file of that name is in the way")
    return OutputError(f"{path}: cannot write the outputs here: {_reason(err)}")


def temp_name(name: str) -> str:
    """The temp file of an artefact, in the same folder, keeping its extension for writers that read the format
    from it (``figure.png`` → ``figure.tmp.png``)."""
    path = Path(name)
    return f"{path.stem}{TEMP_SUFFIX}{path.suffix}"


def stale_names(name: str) -> tuple[str, ...]:
    """Names a previous run may have left for artefact `name`: itself, its temp file and the older
    ``<name>.tmp`` form."""
    return name, temp_name(name), name + TEMP_SUFFIX


class RunFolder:
    """A folder owned by one run (module docstring). Use `claim` or `new_run_folder`; `release` at the end."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path = Path(path)
        self._fd = fd
        self._lock_fd: int | None = None
        self._temps: dict[str, tuple[int, int]] = {}  # name → (st_dev, st_ino) of its temp file

    @classmethod
    def claim(cls, path: str | os.PathLike, *, clean: bool = True) -> RunFolder:
        """Create `path` if needed, lock it and (with `clean`) remove the previous run's artefacts.

        Raises:
            FolderBusy: another run holds the lock.
            OutputError: the folder cannot be made or written (a file in the way, a read-only or virtual
                file system, a name too long, no permission).
        """
        path = Path(path)
        try:
            path.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, _DIR_FLAGS)
        except OSError as err:
            raise _folder_error(path, err) from None
        folder = cls(path, fd)
        try:
            folder._lock()
            if clean:
                folder.remove_artefacts()
        except BaseException:
            folder.release()
            raise
        return folder

    # ------------------------------------------------------------------------------------------ lock

    def _lock(self) -> None:
        """Take the folder's lock: ``flock`` on `LOCK_NAME`, retried if the file was replaced meanwhile."""
        for _ in range(100):
            try:
                fd = os.open(LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644,
                             dir_fd=self._fd)
            except OSError as err:
                raise _folder_error(self.path, err) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise FolderBusy(f"{self.path}: another usvs run (pid {holder}) is writing into this folder; "
                                 "wait for it or choose another --out") from None
            if self._same_file(fd, LOCK_NAME):  # not unlinked by the run that held it just before
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                self._lock_fd = fd
                return
            os.close(fd)
        raise OutputError(f"{self.path}: cannot take the folder's lock {LOCK_NAME}")

    def _same_file(self, fd: int, name: str) -> bool:
        try:
            st = os.stat(name, dir_fd=self._fd, follow_symlinks=False)
        except FileNotFoundError:
            return False
        own = os.fstat(fd)
        return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)

    def release(self) -> None:
        """Remove leftover temp files, drop the lock (its file removed while held) and close the folder."""
        if self._fd < 0:
            return
        for name in list(self._temps):
            try:
                self.discard(name)
            except OutputError:
                pass
        if self._lock_fd is not None:
            try:
                os.unlink(LOCK_NAME, dir_fd=self._fd)  # while held: a waiting run re-checks the inode
            except OSError:
                pass
            os.close(self._lock_fd)
            self._lock_fd = None
        os.close(self._fd)
        self._fd = -1

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.release()

    # ------------------------------------------------------------------------------------------ files

    def _unlink(self, name: str) -> None:
        try:
            os.unlink(name, dir_fd=self._fd)  # removes a symlink itself, never its target
        except FileNotFoundError:
            pass
        except OSError as err:
            raise OutputError(f"{self.path / name}: cannot remove the previous run's file: {_reason(err)}") from None

    def remove_artefacts(self) -> None:
        """Remove every artefact of `ARTEFACTS` and its temp file (symlinks included, not followed)."""
        for name in ARTEFACTS:
            for stale in stale_names(name):
                self._unlink(stale)

    def temp_path(self, name: str) -> Path:
        """A fresh empty temp file for artefact `name`, created without following symlinks; its path, to hand
        to a writer that needs one (Rerun, matplotlib). `commit` checks it is still the file made here."""
        tmp = temp_name(name)
        self._unlink(tmp)
        try:
            fd = os.open(tmp, _NEW_FILE_FLAGS, 0o644, dir_fd=self._fd)
        except OSError as err:
            raise OutputError(f"{self.path / tmp}: cannot write: {_reason(err)}") from None
        st = os.fstat(fd)
        os.close(fd)
        self._temps[name] = (st.st_dev, st.st_ino)
        return self.path / tmp

    def commit(self, name: str) -> Path:
        """fsync the temp file of `name` and rename it over `name` (atomic); returns the artefact's path.

        Raises:
            OutputError: the temp file was replaced meanwhile (e.g. by a symlink), or cannot be synced or renamed.
        """
        tmp, expected = temp_name(name), self._temps.pop(name)
        try:
            fd = os.open(tmp, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=self._fd)
        except OSError as err:
            raise OutputError(f"{self.path / tmp}: temp file gone or replaced: {_reason(err)}") from None
        try:
            st = os.fstat(fd)
            if (st.st_dev, st.st_ino) != expected:
                raise OutputError(f"{self.path / tmp}: temp file replaced during the run; not renamed")
            os.fsync(fd)
            os.replace(tmp, name, src_dir_fd=self._fd, dst_dir_fd=self._fd)
            os.fsync(self._fd)
        except OutputError:
            raise
        except OSError as err:
            raise OutputError(f"{self.path / name}: cannot write: {_reason(err)}") from None
        finally:
            os.close(fd)
        return self.path / name

    def discard(self, name: str) -> None:
        """Remove the temp file of `name`, if any (a run that failed or was interrupted)."""
        self._temps.pop(name, None)
        self._unlink(temp_name(name))

    def write_bytes(self, name: str, data: bytes) -> Path:
        """Write artefact `name` atomically (temp file, fsync, rename); returns its path."""
        self.temp_path(name)
        try:
            fd = os.open(temp_name(name), os.O_WRONLY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=self._fd)
        except OSError as err:
            raise OutputError(f"{self.path / temp_name(name)}: cannot write: {_reason(err)}") from None
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
        except OSError as err:
            raise OutputError(f"{self.path / name}: cannot write: {_reason(err)}") from None
        finally:
            os.close(fd)
        return self.commit(name)

    def write_json(self, name: str, payload: dict) -> Path:
        """Write `payload` as indented JSON (NaN refused: non-finite values must already be null)."""
        return self.write_bytes(name, (json.dumps(payload, indent=2, allow_nan=False) + "\n").encode())


def run_stamp(now: float | None = None) -> str:
    """Local time as ``YYYYmmdd-HHMMSS``, the first part of a run folder's name."""
    return time.strftime("%Y%m%d-%H%M%S", time.localtime(now))


def new_run_folder(root: str | os.PathLike, scene: str, now: float | None = None) -> RunFolder:
    """A new locked folder ``root/<scene>/<stamp>-<n>/`` (exclusive mkdir, smallest free n ≥ 1).

    Raises:
        OutputError: `root/<scene>` cannot be made or written.
    """
    parent = Path(root) / scene
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _folder_error(parent, err) from None
    stamp = run_stamp(now)
    for n in range(1, MAX_RUNS_PER_SECOND + 1):
        path = parent / f"{stamp}-{n}"
        try:
            os.mkdir(path)
        except FileExistsError:
            continue
        except OSError as err:
            raise _folder_error(path, err) from None
        return RunFolder.claim(path, clean=False)
    raise OutputError(f"{parent}: more than {MAX_RUNS_PER_SECOND} runs started in one second")


def write_latest(folder: RunFolder) -> Path:
    """Point ``<scene folder>/latest`` at `folder` (a text file holding the folder's name), atomically."""
    parent = folder.path.parent
    tmp = parent / f".{LATEST}.{os.getpid()}{TEMP_SUFFIX}"
    try:
        fd = os.open(tmp, _NEW_FILE_FLAGS, 0o644)
        try:
            os.write(fd, f"{folder.path.name}\n".encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, parent / LATEST)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{parent / LATEST}: cannot write: {_reason(err)}") from None
    return parent / LATEST


def read_latest(scene_folder: str | os.PathLike) -> Path | None:
    """The run folder ``latest`` names in `scene_folder`, or None if there is none."""
    pointer = Path(scene_folder) / LATEST
    try:
        name = pointer.read_text().strip()
    except (FileNotFoundError, NotADirectoryError):
        return None
    return Path(scene_folder) / name if name else None
