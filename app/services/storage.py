"""Where the server keeps its trial files: trajectories (`.npz` with a `.json` sidecar),
replays, A|B pair replays and replay views, under one root named by a URL (fsspec,
docs/cluster.md#trial-files):

- unset `HANDOVER_STORAGE_URL`: the data folder (`Settings.data_dir`) on this machine;
- `file:///srv/handover`: a folder, e.g. one shared by several machines;
- `memory://name`: this process's memory, for tests (gone when the process stops);
- any other fsspec protocol whose package is installed (`s3://bucket/prefix` with s3fs):
  built for, not tested here.

Every file is named by a *key*, a relative POSIX path under the root
(`sessions/3/trials/00012/trajectory.npz`); keys are what the database stores. A stored key
that is empty, absolute, holds `..`, `.` or a backslash, or (in a local folder) resolves
outside the root through a symlink names no file: nothing outside the root is opened.

Writes are whole or not at all, so a reader never sees half a file: in a local folder
through a `.part` file renamed into place (a crash mid-write leaves at most a stray `.part`
file; nothing is fsynced, like the server's own trial rows), elsewhere as one put
(`pipe_file`), which object stores and memory make atomic.

Workers never see this: they return bytes (`app.services.simulation.TrialFiles`) and the
server writes them here, so no worker needs the server's disk.
"""

from __future__ import annotations

import posixpath
import secrets
from pathlib import Path

import fsspec
from fsspec.implementations.local import LocalFileSystem


class Storage:
    """One root of trial files (a URL fsspec understands), read and written by key."""

    def __init__(self, url: str) -> None:
        """Raises ValueError naming the URL when fsspec knows no such protocol, or its
        package is not installed."""
        try:
            fs, root = fsspec.core.url_to_fs(url)
        except (ValueError, ImportError) as exc:
            raise ValueError(f"storage URL {url!r}: {exc}") from exc
        self.url = url
        self._fs = fs
        self._root = root.rstrip("/")
        self.local_root: Path | None = (
            Path(root).resolve() if isinstance(fs, LocalFileSystem) else None
        )
        """The root as a folder of this machine, or None for any other store."""

    def __repr__(self) -> str:
        return f"Storage({self.url!r})"

    @classmethod
    def folder(cls, path: Path) -> Storage:
        """A local folder (created if missing), named by its plain path: fsspec does not
        undo a file:// URL's percent-encoding."""
        path.mkdir(parents=True, exist_ok=True)
        return cls(str(path.resolve()))

    # ------------------------------------------------------------------ reading

    def local_file(self, key: str | None) -> Path | None:
        """In a local folder, the file `key` names (symlinks followed, inside the root);
        None when it does not name one, or this store is not a local folder."""
        checked = checked_key(key)
        if checked is None or self.local_root is None:
            return None
        full = (self.local_root / checked).resolve()
        if not full.is_relative_to(self.local_root) or not full.is_file():
            return None
        return full

    def is_file(self, key: str | None) -> bool:
        if self.local_root is not None:
            return self.local_file(key) is not None
        checked = checked_key(key)
        return checked is not None and bool(self._fs.isfile(self._full(checked)))

    def read(self, key: str | None) -> bytes:
        """The file's bytes. FileNotFoundError when `key` names no file; OSError when the
        store cannot be read."""
        if self.local_root is not None:
            path = self.local_file(key)
            if path is None:
                raise FileNotFoundError(f"no file {key!r} in {self.url}")
            return path.read_bytes()
        checked = checked_key(key)
        if checked is None:
            raise FileNotFoundError(f"no file {key!r} in {self.url}")
        data: bytes = self._fs.cat_file(self._full(checked))
        return data

    # ------------------------------------------------------------------ writing

    def write(self, key: str, data: bytes) -> str:
        """Write `data` as `key`, whole or not at all; return the key. ValueError for a key
        that names no file under the root; OSError when the store refuses, or when a local
        folder on the way is a symlink out of the root."""
        checked = checked_key(key)
        if checked is None:
            raise ValueError(f"{key!r} is not a relative POSIX path under the storage root")
        if self.local_root is not None:
            path = self.local_root / checked
            path.parent.mkdir(parents=True, exist_ok=True)
            if not path.parent.resolve().is_relative_to(self.local_root):
                raise OSError(f"{key!r} would be written outside the storage root {self.url}")
            partial = path.with_name(f"{path.name}.{secrets.token_hex(4)}.part")
            try:
                partial.write_bytes(data)
                partial.replace(path)
            finally:
                partial.unlink(missing_ok=True)
        else:
            self._fs.pipe_file(self._full(checked), data)
        return checked

    def _full(self, key: str) -> str:
        return f"{self._root}/{key}"


def checked_key(key: str | None) -> str | None:
    """`key` when it is a relative POSIX path of plain names (no `..`, `.`, empty part or
    backslash), else None."""
    if not key or "\\" in key or key.startswith("/"):
        return None
    parts = key.split("/")
    if any(part in ("", ".", "..") for part in parts):
        return None
    return key


def join(*parts: str) -> str:
    """The key of these path parts under the root (`join("pairs", "3_4.viser")`)."""
    return posixpath.join(*parts)


def sibling(key: str, suffix: str) -> str:
    """The key of the file beside `key` with its suffix replaced (`.npz` → `.json`)."""
    return posixpath.splitext(key)[0] + suffix
