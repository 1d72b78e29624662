"""Which host programs the VM runner needs, which Debian packages provide them, and installing them."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
from pathlib import Path

from hil.vcan.errors import MissingToolsError, VcanError

QEMU_PROGRAM = "qemu-system-x86_64"
# Program -> Debian package. The initramfs needs a *static* busybox (there is no libc in it).
VM_TOOL_PACKAGES: dict[str, str] = {
    QEMU_PROGRAM: "qemu-system-x86",
    "busybox (static)": "busybox-static",
    "apt-get": "apt",
    "apt-cache": "apt",
    "dpkg-deb": "dpkg",
}
# What `ddmr vcan setup` installs (apt and dpkg come with every Debian system).
VM_APT_PACKAGES: tuple[str, ...] = ("qemu-system-x86", "busybox-static")
_BUSYBOX_CANDIDATES: tuple[str, ...] = ("/bin/busybox", "/usr/bin/busybox")
_PT_INTERP = 3


def elf_is_static(elf: bytes) -> bool:
    """True when a 64-bit ELF executable has no program interpreter (needs no dynamic loader)."""
    if elf[:4] != b"\x7fELF" or elf[4] != 2:
        return False
    (phoff,) = struct.unpack_from("<Q", elf, 0x20)
    phentsize, phnum = struct.unpack_from("<HH", elf, 0x36)
    for i in range(phnum):
        (p_type,) = struct.unpack_from("<I", elf, phoff + i * phentsize)
        if p_type == _PT_INTERP:
            return False
    return True


def find_static_busybox(*, path: str | None = None) -> Path | None:
    """A statically linked busybox from $PATH (or `path`) or the usual places, else None."""
    candidates = (
        [shutil.which("busybox", path=path)]
        if path is not None
        else [
            shutil.which("busybox"),
            *_BUSYBOX_CANDIDATES,
        ]
    )
    for c in candidates:
        if c and os.path.isfile(c):
            with open(c, "rb") as fh:
                head = fh.read(64 * 1024)
            if elf_is_static(head):
                return Path(c)
    return None


def missing_vm_tools(*, path: str | None = None) -> dict[str, str]:
    """Program -> package for each tool the VM runner needs but cannot find on `path` ($PATH)."""
    missing: dict[str, str] = {}
    for prog, pkg in VM_TOOL_PACKAGES.items():
        if prog == "busybox (static)":
            if find_static_busybox(path=path) is None:
                missing[prog] = pkg
        elif shutil.which(prog, path=path) is None:
            missing[prog] = pkg
    return missing


def require_vm_tools(*, path: str | None = None) -> None:
    """Raise MissingToolsError naming the apt packages when any VM tool is missing."""
    missing = missing_vm_tools(path=path)
    if missing:
        raise MissingToolsError(missing)


def qemu_version() -> str | None:
    exe = shutil.which(QEMU_PROGRAM)
    if exe is None:
        return None
    res = subprocess.run([exe, "--version"], capture_output=True, text=True, check=False)
    return res.stdout.splitlines()[0] if res.returncode == 0 and res.stdout else None


def install_vm_packages(*, update_first: bool = False) -> None:
    """`apt-get install --no-install-recommends` the VM packages (root only); retry after update."""
    if os.geteuid() != 0:
        raise VcanError(
            "installing packages needs root: run "
            f"`sudo apt-get install --no-install-recommends {' '.join(VM_APT_PACKAGES)}`"
        )
    if shutil.which("apt-get") is None:
        raise VcanError("apt-get not found: this helper installs Debian/Ubuntu packages only")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    cmd = ["apt-get", "install", "-y", "-q", "--no-install-recommends", *VM_APT_PACKAGES]
    if update_first:
        subprocess.run(["apt-get", "update", "-q"], env=env, check=False)
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0 and not update_first:
        install_vm_packages(update_first=True)
        return
    if res.returncode != 0:
        raise VcanError(f"`{' '.join(cmd)}` failed:\n{res.stdout[-2000:]}{res.stderr[-2000:]}")
