"""Build driver of the C firmware (firmware/): runs its Makefile, standard library only.

`build(targets)` runs `make -C firmware BUILD=<dir> <targets>` and returns the artefact
paths; a missing toolchain or a failing compile raises FirmwareBuildError with the
compiler's own message (the CLI prints it as one line, exit 2). Host artefacts are
rebuilt only when a source is newer (make's rule), so the tests call `build` freely.
Builds into one directory take turns (an flock on `<build>/.build.lock`): two processes
(parallel test workers, a user's two shells) never run make or the export into the same
tree at once.
"""

from __future__ import annotations

import contextlib
import fcntl
import shutil
import subprocess
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIRMWARE_DIR = Path(__file__).resolve().parent  # this package is the C tree
DEFAULT_BUILD_DIR = REPO / "build" / "firmware"


class FirmwareBuildError(RuntimeError):
    """make or a compiler failed (or is missing); the message is the tool's own output."""


@dataclass(frozen=True, kw_only=True)
class Artefacts:
    """Paths of the built files (some may not exist if their target was not built)."""

    build_dir: Path

    @property
    def host_lib(self) -> Path:
        return self.build_dir / "host" / "libfm.so"

    @property
    def host_replay(self) -> Path:
        return self.build_dir / "host" / "fm_replay"

    @property
    def host_replay_san(self) -> Path:
        return self.build_dir / "host" / "fm_replay_san"

    def host_replay_at(self, level: str) -> Path:
        """The trace runner at -O<level> (`make opt`; O2 is host_replay itself)."""
        return self.host_replay if level == "O2" else self.build_dir / "host" / f"fm_replay_{level}"

    @property
    def m4_elf(self) -> Path:
        return self.build_dir / "m4" / "fm_m4.elf"

    @property
    def m4_replay_elf(self) -> Path:
        return self.build_dir / "m4" / "fm_m4_replay.elf"

    @property
    def m4_bench_elf(self) -> Path:
        return self.build_dir / "m4" / "fm_m4_bench.elf"

    @property
    def socketcan_node(self) -> Path:
        return self.build_dir / "socketcan" / "fm_can_node"

    @property
    def stm32_dir(self) -> Path:
        """The example drive port's STM32G431 objects and image (`make stm32g431`)."""
        return self.build_dir / "stm32g431"

    @property
    def stm32_elf(self) -> Path:
        return self.stm32_dir / "ddmr_drive_stm32g431.elf"

    @property
    def board_host(self) -> Path:
        """The same drive app on the board link of `ddmr conformance --board-cmd`."""
        return self.build_dir / "conformance" / "ddmr_board_host"


def artefacts(build_dir: Path | None = None) -> Artefacts:
    return Artefacts(build_dir=(build_dir or DEFAULT_BUILD_DIR).resolve())


_held: dict[Path, int] = {}  # build dir -> depth of this process's hold (the lock is reentrant here)
_held_guard = threading.Lock()


@contextlib.contextmanager
def _build_lock(build_dir: Path) -> Iterator[None]:
    """Exclusive use of `build_dir` among processes; reentrant within this one (a nested
    call of the same process already holds it: flock on a second descriptor would wait on
    itself)."""
    with _held_guard:
        depth = _held.get(build_dir, 0)
        _held[build_dir] = depth + 1
    try:
        if depth:
            yield
            return
        build_dir.mkdir(parents=True, exist_ok=True)
        with open(build_dir / ".build.lock", "a+b") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    finally:
        with _held_guard:
            _held[build_dir] -= 1


def build_with_protocol(target: str, *, build_dir: Path | None = None) -> Artefacts:
    """Export the protocol C next to the build (only the files that changed, so make
    rebuilds nothing up to date) and make `target` against it (the drive kit, the C
    controller node). Raises OSError or FirmwareBuildError."""
    from protocol.export import export_if_changed

    art = artefacts(build_dir)
    proto = art.build_dir / "protocol"
    with _build_lock(art.build_dir):
        export_if_changed(proto)
        build((target, f"PROTO={proto}"), build_dir=build_dir)
    return art


# the example drive port's bus (its bit timing comes from the bundle exported at this rate)
STM32_BITRATE_BPS = 500_000


def build_stm32_port(*, build_dir: Path | None = None) -> Artefacts:
    """The example drive port: export the board bundle at STM32_BITRATE_BPS next to the
    build (only the files that changed) and make its STM32G431 image and its host build.
    Raises OSError or FirmwareBuildError."""
    from protocol.export import export_if_changed

    art = artefacts(build_dir)
    proto = art.build_dir / f"protocol-{STM32_BITRATE_BPS // 1000}k"
    with _build_lock(art.build_dir):
        export_if_changed(proto, bitrate_bps=STM32_BITRATE_BPS)
        build(("stm32g431", "conformance", f"PROTO={proto}"), build_dir=build_dir)
    return art


def build(targets: tuple[str, ...] = ("host",), *, build_dir: Path | None = None) -> Artefacts:
    """Run the firmware Makefile for `targets` (host, m4, blank, socketcan, all)."""
    art = artefacts(build_dir)
    if shutil.which("make") is None:
        raise FirmwareBuildError("make not found (apt-get install make)")
    cmd = ["make", "--no-print-directory", "-C", str(FIRMWARE_DIR), f"BUILD={art.build_dir}", *targets]
    with _build_lock(art.build_dir):
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        tail = (res.stderr.strip() or res.stdout.strip()).splitlines()[-12:]
        raise FirmwareBuildError(f"{' '.join(cmd)} failed: " + " | ".join(tail))
    return art
