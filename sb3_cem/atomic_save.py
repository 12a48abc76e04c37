"""
Crash-safe saving and integrity-checked loading of SB3 zip archives.

SB3 writes ``model.save(path)`` in place, so a crash mid-save leaves a broken archive where the previous
checkpoint was. Here the archive is written to a temporary file in the same folder and moved over the
target with ``os.replace`` (atomic on POSIX and Windows when both are on one file system).
"""

import io
import os
import pathlib
import tempfile
import zipfile
import zlib
from collections.abc import Callable


def zip_archive_path(path: str | pathlib.Path) -> pathlib.Path:
    """
    The file SB3's ``save()`` writes for ``path``: ``.zip`` is appended when the name has no suffix.

    :param path: path given to ``save()``
    :return: path of the archive on disk
    """
    path = pathlib.Path(path)
    return path if path.suffix else path.with_name(f"{path.name}.zip")


def _new_file_mode(target: pathlib.Path) -> int:
    """
    :param target: file about to be replaced (or created)
    :return: permission bits the replacement should have: the old file's, else the umask's default
    """
    if target.exists():
        return target.stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def save_atomically(write: Callable[[str | io.BufferedIOBase], None], path: str | pathlib.Path | io.BufferedIOBase) -> None:
    """
    Call ``write`` on a temporary file next to the target, flush it to disk, then rename it over the target.

    If ``write`` raises (or the process dies) the previous file at ``path`` is left untouched.

    :param write: function that writes the archive to the path (or file object) it is given
    :param path: destination; a file object is written directly (there is nothing to rename)
    """
    if isinstance(path, io.BufferedIOBase):
        write(path)
        return
    target = zip_archive_path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    # The temporary name keeps the ".zip" suffix so that SB3 does not append another one.
    handle, temporary = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp.zip")
    os.close(handle)
    try:
        write(temporary)
        with open(temporary, "rb") as written:
            os.fsync(written.fileno())
        os.chmod(temporary, _new_file_mode(target))
        os.replace(temporary, target)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise


def check_zip_archive(path: str | pathlib.Path | io.BufferedIOBase) -> None:
    """
    Raise a ``ValueError`` naming the file when the archive SB3 would load from ``path`` is truncated or corrupt.

    Missing files are left for SB3 to report (``FileNotFoundError``); file objects are not checked.

    :param path: path given to ``load()`` (SB3 also tries it with ``.zip`` appended)
    """
    if isinstance(path, io.BufferedIOBase):
        return
    candidates = [pathlib.Path(path), pathlib.Path(f"{path}.zip")]
    existing = next((candidate for candidate in candidates if candidate.is_file()), None)
    if existing is None:
        return
    try:
        with zipfile.ZipFile(existing) as archive:
            bad_member = archive.testzip()
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as error:
        raise ValueError(f"The model file '{existing}' is truncated or corrupt: {error}") from error
    if bad_member is not None:
        raise ValueError(f"The model file '{existing}' is corrupt: member '{bad_member}' fails its CRC check")
