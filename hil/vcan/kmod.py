"""Kernel-module bookkeeping without kmod: read `depends=` from a .ko, order insmod calls.

Debian's linux-image package ships no modules.dep (depmod writes it at install time),
and the hosts this runs on may have no kmod at all. So dependencies are read straight
from each module's ELF `.modinfo` section, written out in modules.dep format (kept in
the cache so a person can read what was chosen), and turned into an insmod order in
which every module comes after the modules it needs.
"""

from __future__ import annotations

import gzip
import lzma
import struct
from collections.abc import Iterable, Mapping
from pathlib import Path

from hil.vcan.errors import VcanError

# Modules the guest needs: CAN core + raw/BCM sockets + vcan, the 9p filesystem over
# virtio (to mount the host's /). Their dependencies (netfs, fscache, 9pnet, virtio,
# virtio_ring, virtio_pci_*_dev, ...) are found from .modinfo, not listed here.
GUEST_MODULES: tuple[str, ...] = (
    "can",
    "can_raw",
    "can_bcm",
    "vcan",
    "9p",
    "9pnet_virtio",
    "virtio_pci",
)

_KO_SUFFIXES: tuple[str, ...] = (".ko", ".ko.xz", ".ko.gz")


def module_name(path_or_name: str) -> str:
    """Canonical module name: basename without .ko[.xz|.gz], '-' folded to '_' (as the kernel does)."""
    base = path_or_name.rsplit("/", 1)[-1]
    for suffix in _KO_SUFFIXES:
        if base.endswith(suffix):
            base = base[: -len(suffix)]
            break
    return base.replace("-", "_")


def _read_ko_bytes(path: Path) -> bytes:
    data = path.read_bytes()
    if path.name.endswith(".xz"):
        return lzma.decompress(data)
    if path.name.endswith(".gz"):
        return gzip.decompress(data)
    return data


def modinfo_from_elf(elf: bytes) -> dict[str, list[str]]:
    """Key -> values of a kernel module's `.modinfo` section (ELF64 little-endian only).

    The section is a run of NUL-terminated `key=value` strings; keys may repeat (alias).
    """
    if elf[:4] != b"\x7fELF" or elf[4] != 2 or elf[5] != 1:
        raise VcanError("not an ELF64 little-endian kernel module")
    (shoff,) = struct.unpack_from("<Q", elf, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", elf, 0x3A)

    def section(i: int) -> tuple[int, int, int]:
        name, _type, _flags, _addr, offset, size = struct.unpack_from(
            "<IIQQQQ", elf, shoff + i * shentsize
        )
        return name, offset, size

    _, strtab_off, strtab_size = section(shstrndx)
    strtab = elf[strtab_off : strtab_off + strtab_size]
    for i in range(shnum):
        name_off, offset, size = section(i)
        name = strtab[name_off : strtab.index(b"\0", name_off)]
        if name == b".modinfo":
            info: dict[str, list[str]] = {}
            for entry in elf[offset : offset + size].split(b"\0"):
                if b"=" in entry:
                    key, _, value = entry.decode("utf-8", "replace").partition("=")
                    info.setdefault(key, []).append(value)
            return info
    return {}


def read_depends(ko_path: Path) -> list[str]:
    """Canonical names of the modules `ko_path` depends on (its modinfo `depends=` field)."""
    info = modinfo_from_elf(_read_ko_bytes(ko_path))
    deps = ",".join(info.get("depends", []))
    return [module_name(d) for d in deps.split(",") if d]


def index_modules(modules_dir: Path) -> dict[str, str]:
    """Canonical name -> path relative to `modules_dir` (e.g. 'kernel/net/can/can.ko')."""
    index: dict[str, str] = {}
    for path in sorted((modules_dir / "kernel").rglob("*")):
        if path.name.endswith(_KO_SUFFIXES):
            index[module_name(path.name)] = path.relative_to(modules_dir).as_posix()
    return index


def parse_builtin(text: str) -> frozenset[str]:
    """Canonical names in a modules.builtin file (one 'kernel/.../x.ko' per line)."""
    return frozenset(module_name(line.strip()) for line in text.splitlines() if line.strip())


def parse_modules_dep(text: str) -> dict[str, list[str]]:
    """modules.dep ('path: dep-path dep-path ...') -> canonical name -> canonical dependency names."""
    deps: dict[str, list[str]] = {}
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if ":" not in line:
            raise VcanError(f"malformed modules.dep line (no ':'): {line!r}")
        target, _, rest = line.partition(":")
        deps[module_name(target.strip())] = [module_name(d) for d in rest.split()]
    return deps


def format_modules_dep(paths: Mapping[str, str], deps: Mapping[str, Iterable[str]]) -> str:
    """The inverse of parse_modules_dep for the modules in `deps` (paths: name -> relative path)."""
    lines = []
    for name in sorted(deps):
        dep_paths = " ".join(paths[d] for d in deps[name])
        lines.append(f"{paths[name]}:{' ' + dep_paths if dep_paths else ''}")
    return "\n".join(lines) + "\n"


def dependency_closure(
    wanted: Iterable[str],
    *,
    depends_of: Mapping[str, list[str]] | None = None,
    modules_dir: Path | None = None,
    index: Mapping[str, str] | None = None,
    builtin: frozenset[str] = frozenset(),
) -> dict[str, list[str]]:
    """Name -> direct dependencies for `wanted` and everything they need, minus built-ins.

    Dependencies come from `depends_of` (a parsed modules.dep) when given, else from the
    .modinfo of each module file under `modules_dir` located through `index`.
    """
    result: dict[str, list[str]] = {}
    todo = [module_name(w) for w in wanted]
    while todo:
        name = todo.pop()
        if name in result or name in builtin:
            continue
        if depends_of is not None:
            if name not in depends_of:
                raise VcanError(f"kernel module {name!r} is neither in modules.dep nor built in")
            deps = list(depends_of[name])
        else:
            if modules_dir is None or index is None or name not in index:
                raise VcanError(f"kernel module {name!r} is neither shipped as a .ko nor built in")
            deps = read_depends(modules_dir / index[name])
        deps = [d for d in deps if d not in builtin]
        result[name] = deps
        todo.extend(deps)
    return result


def load_order(deps: Mapping[str, Iterable[str]]) -> list[str]:
    """insmod order: each module after all it depends on; ties broken by name (deterministic).

    Raises VcanError on a dependency cycle or a dependency missing from `deps`.
    """
    pending = {name: set(d) for name, d in deps.items()}
    for name, d in pending.items():
        missing = d - pending.keys()
        if missing:
            raise VcanError(f"module {name!r} depends on {sorted(missing)} which are not available")
    order: list[str] = []
    done: set[str] = set()
    while pending:
        ready = sorted(n for n, d in pending.items() if d <= done)
        if not ready:
            raise VcanError(f"dependency cycle among kernel modules {sorted(pending)}")
        for n in ready:
            order.append(n)
            done.add(n)
            del pending[n]
    return order
