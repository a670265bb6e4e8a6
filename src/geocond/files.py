"""Writing files and folders, the one way geocond does it: never through a link someone placed.

Every file is made under a fresh, unique name in its target's own folder (:func:`tempfile.mkstemp`,
which creates it with ``O_EXCL``: it never opens a link planted under the temporary's name),
written, flushed to disk and renamed over the target (:func:`os.replace`: a link at the target's
name is replaced, never written through). A reader sees the old file or the new one, never half of
one. :func:`write_text` and :func:`write_bytes` write data; :func:`replacing` (and
:func:`write_with`) hands the temporary's path to a library that writes by path (``torch.save``,
h5py, ``np.savez``, safetensors, matplotlib, imageio); the temporary keeps the target's suffix, since
several of them choose their format by it. :func:`temporary_beside` and :func:`commit` are the two
halves of :func:`replacing`, for a writer whose own ``try``/``finally`` removes the temporary. A folder is built the same way (:func:`replacing_folder`,
:func:`tempfile.mkdtemp`) and swapped in. A temporary never leaves its target's folder, so the rename
never crosses file systems, even when ``--out`` is a link to another one.

The files geocond keeps open under a fixed name (a lock, the partial records it appends to) are
opened with ``O_NOFOLLOW`` (:func:`open_appending`), and the folders geocond fills inside a folder it
was given are made by :func:`make_folders`: a link there is refused, naming it. A command checks its
``--out`` with :func:`check_output_folder` or :func:`check_output_file` (and creates it with
:func:`output_folder` or :func:`output_file`): a link the user gave as ``--out`` is followed (they
named it), a dangling one is refused naming its target.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Callable, Iterator, TypeVar

from geocond.errors import InputError

CACHE_ROOT_ENV = "GEOCOND_CACHE"  # geocond's cache folder: the scenes, decimated meshes, compiled kernels


def cache_folder(name: str) -> Path:
    """``name`` in geocond's cache folder, ``$GEOCOND_CACHE`` (default ``~/.cache/geocond``): the
    user's own caches, never a results folder (their entries are reused by this user only)."""
    return Path(os.environ.get(CACHE_ROOT_ENV, Path.home() / ".cache" / "geocond")).expanduser() / name


T = TypeVar("T")

# A temporary's name: "." + the target's name (shortened: mkstemp adds 8 characters and the
# suffix, and a name has at most 255 bytes) + "." + random + the target's suffix.
_NAME_PART = 100


def _umask() -> int:
    """The process's umask, read without changing it (os.umask sets it, racing other threads)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _temporary_affixes(target: Path) -> tuple[str, str]:
    name = os.fsencode(target.name)[:_NAME_PART].decode("utf-8", "ignore")  # bytes count, not characters
    return f".{name}.", target.suffix[:20]


def _fsync_folder(folder: Path) -> None:
    """The rename itself reaches the disk (best effort: some file systems refuse a folder's fsync)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _mkstemp(target: Path) -> tuple[int, Path]:
    prefix, suffix = _temporary_affixes(target)
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=target.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # as open() would make it (mkstemp makes it private)
    except BaseException:
        os.close(fd)
        os.unlink(name)
        raise
    return fd, Path(name)


def temporary_beside(target) -> Path:
    """A fresh, empty file in ``target``'s folder, with its suffix, for a library to write by path;
    then :func:`commit` it, or remove it (``with`` :func:`replacing` does both)."""
    fd, tmp = _mkstemp(Path(target))
    os.close(fd)
    return tmp


def commit(tmp, target) -> Path:
    """Flush ``tmp`` to disk and rename it over ``target``. ``tmp`` must still be a plain file: a link
    someone swapped in under its name meanwhile is refused (``O_NOFOLLOW``), not moved into place."""
    tmp, target = Path(tmp), Path(target)
    fd = os.open(tmp, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, f"{tmp} is no longer a plain file; not moved to {target}")
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, target)
    _fsync_folder(target.parent)
    return target


@contextlib.contextmanager
def replacing(target) -> Iterator[Path]:
    """The path of a fresh, empty file in ``target``'s folder (same suffix), for the ``with`` body to
    write by path; renamed over ``target`` when the body ends normally, removed when it raises."""
    tmp = temporary_beside(target)
    try:
        yield tmp
        commit(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_with(target, write: Callable[[Path], T]) -> T:
    """``write(temporary path)`` (a library that writes by path), then the temporary renamed over
    ``target`` (:func:`replacing`); returns what ``write`` returned."""
    with replacing(target) as tmp:
        return write(tmp)


def write_bytes(target, data: bytes) -> Path:
    """``data`` as the file ``target`` (made fresh, then renamed over it)."""
    target = Path(target)
    fd, tmp = _mkstemp(target)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        commit(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    return target


def write_text(target, text: str, encoding: str = "utf-8") -> Path:
    """``text`` as the file ``target`` (made fresh, then renamed over it)."""
    return write_bytes(target, text.encode(encoding))


@contextlib.contextmanager
def replacing_folder(target) -> Iterator[Path]:
    """A fresh, empty folder beside ``target`` for the ``with`` body to fill; swapped in for
    ``target`` when the body ends normally (what was there, a folder, a file or a link, is removed,
    never followed), removed when it raises."""
    target = Path(target)
    prefix, _ = _temporary_affixes(target)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=target.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        yield tmp
        _swap_in_folder(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_folder(target.parent)


def _swap_in_folder(new: Path, target: Path) -> None:
    try:
        os.rename(new, target)  # no target, or an empty folder: replaced at once
        return
    except OSError as err:
        if err.errno not in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
            raise
    prefix, _ = _temporary_affixes(target)
    aside = Path(tempfile.mkdtemp(prefix=prefix + "old-", dir=target.parent))
    os.rename(target, aside / "old")  # the name itself moves: a link is not followed
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(aside / "old", target)
        aside.rmdir()
        raise
    shutil.rmtree(aside, ignore_errors=True)  # removes a link, not what it points to


def open_appending(path, mode: str = "a+b", what: str = "file"):
    """``path`` opened for appending (created if absent), never through a link (``O_NOFOLLOW``): a
    link there is an InputError naming it and its target."""
    path = Path(path)
    flags = os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        fd = os.open(path, flags, 0o666)
    except OSError as err:
        if err.errno == errno.ELOOP and path.is_symlink():
            raise InputError(f"{path}: is a link (to {os.readlink(path)}); geocond writes its {what} "
                             "only as a file of its own, never through a link: remove the link") from None
        raise
    return os.fdopen(fd, mode)


def refuse_link(path, what: str) -> None:
    """InputError when ``path`` is a link: geocond writes ``what`` there, and would write through it."""
    path = Path(path)
    if path.is_symlink():
        raise InputError(f"{path}: is a link (to {os.readlink(path)}) where geocond writes {what}; it never "
                         "writes through a link: replace the link by a folder (or remove it)")


def make_folders(root, relative) -> Path:
    """``root / relative``, creating each folder below ``root`` that is missing; a link among them is
    refused (:func:`refuse_link`), so nothing written there lands outside ``root``."""
    root, here = Path(root), Path(root)
    for part in Path(relative).parts:
        here = here / part
        refuse_link(here, f"a folder of {root}")
        here.mkdir(exist_ok=True)
    return here


def _dangling_link(path: Path) -> tuple[Path, str] | None:
    """(the link, its target) for the first component of ``path`` that is a link to nothing."""
    for p in [*reversed(path.parents), path]:
        if p.is_symlink() and not p.exists():
            return p, os.readlink(p)
    return None


def _nearest_existing(path: Path) -> Path:
    for p in [path, *path.parents]:
        if os.path.lexists(p):
            return p
    return path


def check_output_folder(path, option: str = "--out") -> Path:
    """``path`` as a folder a command may write in, checked but not created: a folder, a link to
    one, or nothing yet. A dangling link and a file are InputErrors naming them."""
    path = Path(path)
    dangling = _dangling_link(path)
    if dangling is not None:
        link, target = dangling
        where = "" if link == path else f" ({link} in its path)"
        raise InputError(f"{option} {link} is a link to {target}, which does not exist{where}")
    if path.exists() and not path.is_dir():
        raise InputError(f"{option} {path}: exists and is not a folder; expected an output folder")
    return path


def output_folder(path, option: str = "--out") -> Path:
    """``path`` checked (:func:`check_output_folder`) and created with its parents."""
    path = check_output_folder(path, option)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"{option} {path}: cannot write in {_nearest_existing(path)}: "
                         f"{err.strerror or err}") from None
    return path


def check_output_file(path, option: str = "--out") -> Path:
    """``path`` as a file a command may write, checked but not created: not a folder, and its folder
    a folder, a link to one, or nothing yet (:func:`check_output_folder`)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{option} {path}: is a folder; expected a file path")
    check_output_folder(path.parent, option=f"{option} {path}: its folder")
    return path


def output_file(path, option: str = "--out") -> Path:
    """``path`` checked (:func:`check_output_file`), its folder created with its parents."""
    path = check_output_file(path, option)
    output_folder(path.parent, option=f"{option} {path}: its folder")
    return path
