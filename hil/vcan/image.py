"""The cached VM image: Debian's kernel plus a small initramfs built around it.

First use: `apt-get download` the kernel package that `linux-image-amd64` depends on,
unpack it with `dpkg-deb -x` in a scratch directory inside the cache, keep the kernel and the
modules the guest needs, write the initramfs (static busybox + modules + /init), delete the
scratch. Later uses find manifest.json and reuse the files. A lock file serialises
concurrent builders (two CI jobs starting at once).
"""

from __future__ import annotations

import fcntl
import gzip
import json
import lzma
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from hil.vcan import cpio, kmod
from hil.vcan.errors import VcanError
from hil.vcan.guest import init_script
from hil.vcan.tools import find_static_busybox

# Bump when the initramfs layout or /init changes, so old caches are rebuilt.
IMAGE_FORMAT = 2
KERNEL_METAPACKAGE = "linux-image-amd64"
MANIFEST = "manifest.json"

Progress = Callable[[str], None]


def _no_progress(_msg: str) -> None:
    pass


def stderr_progress(msg: str) -> None:
    print(f"ddmr vcan: {msg}", file=sys.stderr, flush=True)


def default_cache_dir() -> Path:
    """$DDMR_VCAN_CACHE, else $XDG_CACHE_HOME/ddmr-hil/vcan-vm, else ~/.cache/ddmr-hil/vcan-vm."""
    env = os.environ.get("DDMR_VCAN_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ddmr-hil" / "vcan-vm"


@dataclass(frozen=True, kw_only=True)
class VmImage:
    cache_dir: Path
    kernel_package: str
    kernel_version: str
    kernel: Path  # vmlinux (PVH entry) when it could be unpacked, else the bzImage
    boot_protocol: str  # "pvh" or "bzimage"
    initramfs: Path
    modules: tuple[str, ...]  # insmod order
    deb_size_bytes: int  # download size of the kernel package
    build_time_s: float  # wall time of the first build (download included)


def parse_apt_depends(text: str, metapackage: str = KERNEL_METAPACKAGE) -> str:
    """The versioned kernel package from `apt-cache depends linux-image-amd64` output."""
    for line in text.splitlines():
        m = re.match(r"\s*(?:\|)?Depends:\s*(linux-image-\S+)", line)
        if m and m.group(1) != metapackage:
            return m.group(1)
    raise VcanError(
        f"cannot find the kernel package {metapackage} depends on; run `apt-get update` "
        f"(apt-cache said: {text.strip()[:200]!r})"
    )


def resolve_kernel_package() -> str:
    res = subprocess.run(
        ["apt-cache", "depends", KERNEL_METAPACKAGE], capture_output=True, text=True, check=False
    )
    if res.returncode != 0:
        raise VcanError(
            f"`apt-cache depends {KERNEL_METAPACKAGE}` failed ({res.stderr.strip()}); run `apt-get update` first"
        )
    return parse_apt_depends(res.stdout)


def load_image(cache_dir: Path) -> VmImage | None:
    """The cached image if it is complete and of the current format, else None."""
    try:
        meta = json.loads((cache_dir / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    if meta.get("format") != IMAGE_FORMAT:
        return None
    img = VmImage(
        cache_dir=cache_dir,
        kernel_package=meta["kernel_package"],
        kernel_version=meta["kernel_version"],
        kernel=cache_dir / meta["kernel"],
        boot_protocol=meta["boot_protocol"],
        initramfs=cache_dir / meta["initramfs"],
        modules=tuple(meta["modules"]),
        deb_size_bytes=int(meta["deb_size_bytes"]),
        build_time_s=float(meta["build_time_s"]),
    )
    if not (img.kernel.is_file() and img.initramfs.is_file()):
        return None
    return img


def cache_size_bytes(cache_dir: Path) -> int:
    return (
        sum(p.stat().st_size for p in cache_dir.rglob("*") if p.is_file())
        if cache_dir.is_dir()
        else 0
    )


@contextmanager
def _locked(cache_dir: Path) -> Iterator[None]:
    cache_dir.mkdir(parents=True, exist_ok=True)
    with open(cache_dir / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def ensure_image(cache_dir: Path | None = None, *, progress: Progress = _no_progress) -> VmImage:
    """The cached image, building it first if needed (downloads ~70 MB on first use)."""
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    img = load_image(cache_dir)
    if img is not None:
        return img
    with _locked(cache_dir):
        img = load_image(cache_dir)  # another process may have built it while we waited
        if img is not None:
            return img
        return _build_image(cache_dir, progress)


def _ko_bytes(path: Path) -> bytes:
    data = path.read_bytes()
    if path.name.endswith(".xz"):
        return lzma.decompress(data)
    if path.name.endswith(".gz"):
        return gzip.decompress(data)
    return data


_XZ_MAGIC = b"\xfd7zXZ\x00"
_GZIP_MAGIC = b"\x1f\x8b\x08"
_PT_NOTE = 4
_XEN_ELFNOTE_PHYS32_ENTRY = 18


def extract_vmlinux(bzimage: bytes) -> bytes | None:
    """The ELF kernel inside a bzImage (xz or gzip payload, as the kernel's extract-vmlinux), or None."""
    for magic, make in (
        (_XZ_MAGIC, lambda: lzma.LZMADecompressor(format=lzma.FORMAT_XZ)),
        (_GZIP_MAGIC, lambda: zlib.decompressobj(16 + zlib.MAX_WBITS)),
    ):
        start = bzimage.find(magic)
        while start >= 0:
            try:
                out = make().decompress(bzimage[start:])
            except (lzma.LZMAError, zlib.error):
                out = b""
            if out[:4] == b"\x7fELF":
                return out
            start = bzimage.find(magic, start + 1)
    return None


def elf_has_pvh_note(elf: bytes) -> bool:
    """True when a 64-bit ELF carries the Xen PHYS32_ENTRY note QEMU needs to boot it directly."""
    if elf[:4] != b"\x7fELF" or elf[4] != 2:
        return False
    (phoff,) = struct.unpack_from("<Q", elf, 0x20)
    phentsize, phnum = struct.unpack_from("<HH", elf, 0x36)
    for i in range(phnum):
        p_type, _flags, p_offset, _vaddr, _paddr, p_filesz = struct.unpack_from(
            "<IIQQQQ", elf, phoff + i * phentsize
        )
        if p_type != _PT_NOTE:
            continue
        off, end = p_offset, p_offset + p_filesz
        while off + 12 <= end:
            namesz, descsz, n_type = struct.unpack_from("<III", elf, off)
            name = elf[off + 12 : off + 12 + namesz].rstrip(b"\0")
            if name == b"Xen" and n_type == _XEN_ELFNOTE_PHYS32_ENTRY:
                return True
            off += 12 + ((namesz + 3) & ~3) + ((descsz + 3) & ~3)
    return False


def build_initramfs(*, busybox: bytes, modules: list[tuple[str, bytes]]) -> bytes:
    """newc archive: /bin/busybox, /init, /dev/console, mount points, lib/modules/<name>.ko in order."""
    module_files = [f"/lib/modules/{name}.ko" for name, _ in modules]
    entries = [
        cpio.dir_entry("bin"),
        cpio.dir_entry("dev"),
        cpio.chardev_entry("dev/console", 5, 1),
        cpio.dir_entry("proc"),
        cpio.dir_entry("sys"),
        cpio.dir_entry("host"),
        cpio.dir_entry("lib"),
        cpio.dir_entry("lib/modules"),
        cpio.file_entry("bin/busybox", busybox, executable=True),
        cpio.symlink_entry("bin/sh", "busybox"),
        cpio.file_entry("init", init_script(module_files=module_files).encode(), executable=True),
        *(cpio.file_entry(f"lib/modules/{name}.ko", data) for name, data in modules),
    ]
    return cpio.newc_archive(entries)


def _build_image(cache_dir: Path, progress: Progress) -> VmImage:
    t0 = time.monotonic()
    busybox = find_static_busybox()
    if busybox is None:
        raise VcanError(
            "no static busybox: `apt-get install --no-install-recommends busybox-static`"
        )
    package = resolve_kernel_package()
    with tempfile.TemporaryDirectory(prefix="build-", dir=cache_dir) as scratch_s:
        scratch = Path(scratch_s)
        os.chmod(scratch, 0o755)  # apt-get download drops to user _apt where it can
        progress(f"downloading {package} (apt-get download, ~70 MB, first run only)")
        res = subprocess.run(
            ["apt-get", "download", "-q", package],
            cwd=scratch,
            capture_output=True,
            text=True,
            check=False,
        )
        debs = sorted(scratch.glob("*.deb"))
        if res.returncode != 0 or not debs:
            raise VcanError(
                f"`apt-get download {package}` failed: {res.stderr.strip()[-500:]}; try `apt-get update`"
            )
        deb = debs[0]
        deb_size = deb.stat().st_size
        progress(f"unpacking {deb.name} ({deb_size / 1e6:.0f} MB)")
        root = scratch / "root"
        res = subprocess.run(
            ["dpkg-deb", "-x", str(deb), str(root)], capture_output=True, text=True, check=False
        )
        if res.returncode != 0:
            raise VcanError(f"`dpkg-deb -x {deb.name}` failed: {res.stderr.strip()[-500:]}")
        deb.unlink()
        vmlinuz_src = sorted((root / "boot").glob("vmlinuz-*"))
        if not vmlinuz_src:
            raise VcanError(f"{package} contains no boot/vmlinuz-*")
        version = vmlinuz_src[0].name.removeprefix("vmlinuz-")
        mod_dir = next(
            (
                d
                for d in (root / "lib/modules" / version, root / "usr/lib/modules" / version)
                if d.is_dir()
            ),
            None,
        )
        if mod_dir is None:
            raise VcanError(f"{package} contains no lib/modules/{version}")
        progress(f"building the initramfs (kernel {version}, busybox {busybox})")
        builtin_file = mod_dir / "modules.builtin"
        builtin = (
            kmod.parse_builtin(builtin_file.read_text()) if builtin_file.is_file() else frozenset()
        )
        index = kmod.index_modules(mod_dir)
        dep_file = mod_dir / "modules.dep"
        if dep_file.is_file():  # a distribution that ships depmod's output
            deps = kmod.dependency_closure(
                kmod.GUEST_MODULES,
                depends_of=kmod.parse_modules_dep(dep_file.read_text()),
                builtin=builtin,
            )
        else:
            deps = kmod.dependency_closure(
                kmod.GUEST_MODULES, modules_dir=mod_dir, index=index, builtin=builtin
            )
        order = kmod.load_order(deps)
        modules = [(name, _ko_bytes(mod_dir / index[name])) for name in order]
        initramfs = build_initramfs(busybox=busybox.read_bytes(), modules=modules)
        initramfs_name = f"initramfs-{version}.cpio"
        vmlinux = extract_vmlinux(vmlinuz_src[0].read_bytes())
        if vmlinux is not None and elf_has_pvh_note(vmlinux):
            # QEMU enters an uncompressed kernel at its PVH entry: no firmware-side kernel
            # set-up and no decompression under TCG; boot to the command drops from ~6-9 s
            # to ~3-4 s for ~66 MB more in the cache.
            kernel_name, boot_protocol = f"vmlinux-{version}", "pvh"
            (cache_dir / kernel_name).write_bytes(vmlinux)
        else:
            kernel_name, boot_protocol = f"vmlinuz-{version}", "bzimage"
            shutil.copyfile(vmlinuz_src[0], cache_dir / kernel_name)
        (cache_dir / initramfs_name).write_bytes(initramfs)
        (cache_dir / "modules.dep").write_text(kmod.format_modules_dep(index, deps))
    build_s = time.monotonic() - t0
    meta = {
        "format": IMAGE_FORMAT,
        "kernel_package": package,
        "kernel_version": version,
        "kernel": kernel_name,
        "boot_protocol": boot_protocol,
        "initramfs": initramfs_name,
        "modules": order,
        "deb_size_bytes": deb_size,
        "build_time_s": round(build_s, 2),
        "built_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    tmp = cache_dir / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    tmp.replace(
        cache_dir / MANIFEST
    )  # the manifest appears last: a half-built cache is never "ready"
    progress(
        f"VM image cached in {cache_dir} ({cache_size_bytes(cache_dir) / 1e6:.1f} MB, {build_s:.1f} s)"
    )
    img = load_image(cache_dir)
    assert img is not None
    return img
