"""A minimal writer of the cpio 'newc' format the kernel unpacks as an initramfs.

Written here so the host needs no `cpio` program. Entries are written in the order given,
with mtime 0 and fixed inode numbers, so the same inputs give the same bytes.
"""

from __future__ import annotations

import stat
from dataclasses import dataclass

_MAGIC = b"070701"


@dataclass(frozen=True, kw_only=True)
class CpioEntry:
    """One archive member. `mode` includes the file-type bits (stat.S_IFREG | 0o755, ...)."""

    path: str  # relative, no leading '/'
    mode: int
    data: bytes = b""  # file contents, or the target of a symlink
    rdev_major: int = 0  # character/block devices only
    rdev_minor: int = 0


def file_entry(path: str, data: bytes, *, executable: bool = False) -> CpioEntry:
    return CpioEntry(path=path, mode=stat.S_IFREG | (0o755 if executable else 0o644), data=data)


def dir_entry(path: str) -> CpioEntry:
    return CpioEntry(path=path, mode=stat.S_IFDIR | 0o755)


def symlink_entry(path: str, target: str) -> CpioEntry:
    return CpioEntry(path=path, mode=stat.S_IFLNK | 0o777, data=target.encode())


def chardev_entry(path: str, major: int, minor: int) -> CpioEntry:
    return CpioEntry(path=path, mode=stat.S_IFCHR | 0o600, rdev_major=major, rdev_minor=minor)


def _pad4(n: int) -> bytes:
    return b"\0" * (-n % 4)


def _header(
    *, ino: int, mode: int, nlink: int, filesize: int, rdev: tuple[int, int], namesize: int
) -> bytes:
    fields = (ino, mode, 0, 0, nlink, 0, filesize, 0, 0, rdev[0], rdev[1], namesize, 0)
    return _MAGIC + b"".join(b"%08X" % f for f in fields)


def newc_archive(entries: list[CpioEntry]) -> bytes:
    """The archive bytes, terminated by the TRAILER!!! record."""
    out = bytearray()
    for ino, e in enumerate([*entries, CpioEntry(path="TRAILER!!!", mode=0)], start=1):
        if e.path.startswith("/") or not e.path:
            raise ValueError(f"cpio entry path must be relative and non-empty: {e.path!r}")
        name = e.path.encode() + b"\0"
        is_dir = stat.S_ISDIR(e.mode)
        hdr = _header(
            ino=0 if e.path == "TRAILER!!!" else ino,
            mode=e.mode,
            nlink=2 if is_dir else 1,
            filesize=len(e.data),
            rdev=(e.rdev_major, e.rdev_minor),
            namesize=len(name),
        )
        out += hdr + name
        out += _pad4(len(hdr) + len(name))
        out += e.data + _pad4(len(e.data))
    return bytes(out)
