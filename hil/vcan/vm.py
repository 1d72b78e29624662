"""Run one command inside a throwaway QEMU VM whose kernel has vcan; stream its output back.

The guest mounts the host's / over 9p, so the command sees the same checkout, venv and /tmp.
Exit status: the command's own; EXIT_TIMEOUT when the guest was killed after `timeout_s`;
EXIT_VM_FAILED when the VM could not run the command (boot, 9p, vcan set-up failed).
"""

from __future__ import annotations

import os
import secrets
import selectors
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from hil.vcan.console import ConsoleDemux
from hil.vcan.errors import VcanError
from hil.vcan.guest import kernel_cmdline, run_script
from hil.vcan.image import Progress, VmImage, ensure_image, stderr_progress
from hil.vcan.tools import QEMU_PROGRAM, require_vm_tools

EXIT_TIMEOUT = 124  # as coreutils `timeout`
EXIT_VM_FAILED = 125  # as `timeout`/`docker run` when the runner itself failed
DEFAULT_TIMEOUT_S = 900.0
DEFAULT_CHANNELS: tuple[str, ...] = ("vcan0",)
# Variables carried from the host into the guest when set (plus every DDMR_* one).
CARRIED_ENV: tuple[str, ...] = (
    "PATH",
    "HOME",
    "USER",
    "LOGNAME",
    "LANG",
    "LC_ALL",
    "LC_CTYPE",
    "TZ",
    "TERM",
    "CI",
    "VIRTUAL_ENV",
    "PYTHONPATH",
    "PYTHONUNBUFFERED",
    "PYTHONHASHSEED",
    "PYTHONDONTWRITEBYTECODE",
    "PYTEST_ADDOPTS",
    "TMPDIR",
    "NO_COLOR",
    "FORCE_COLOR",
)
GUEST_MARK_ENV = "DDMR_VCAN_GUEST"  # set to "1" inside the guest


@dataclass(frozen=True, kw_only=True)
class VmConfig:
    """QEMU machine: TCG with -cpu max (numpy needs the host's ISA; KVM hung on these hosts)."""

    cpus: int = 2
    memory_mib: int = 2048
    accel: str = "tcg"
    cpu_model: str = "max"


@dataclass(frozen=True, kw_only=True)
class VmRunResult:
    rc: int  # the command's status, or EXIT_TIMEOUT / EXIT_VM_FAILED
    timed_out: bool
    failure: str | None  # why the VM could not run the command, when rc == EXIT_VM_FAILED
    boot_s: float | None  # QEMU start -> command start (BEGIN marker seen)
    command_s: float | None  # command start -> END marker
    total_s: float  # QEMU start -> QEMU exit
    boot_log: str  # console text before the command started (for diagnosis)


def guest_environment(
    host_env: Mapping[str, str], extra: Mapping[str, str] | None = None
) -> dict[str, str]:
    """The variables the guest command gets: CARRIED_ENV and DDMR_* from the host, then `extra`."""
    env = {k: v for k, v in host_env.items() if k in CARRIED_ENV or k.startswith("DDMR_")}
    env.setdefault("PATH", "/usr/local/bin:/usr/bin:/bin:/usr/local/sbin:/usr/sbin:/sbin")
    env.setdefault("HOME", "/root")
    env.update(extra or {})
    env[GUEST_MARK_ENV] = "1"
    return env


def qemu_command(
    *, image: VmImage, run_dir: str, channels: Sequence[str], config: VmConfig, host_is_root: bool
) -> list[str]:
    """The QEMU argv. The console is the first serial port on QEMU's stdout; no monitor, no NIC."""
    # passthrough keeps the guest's root-owned files root-owned on the host, which needs a root
    # host; without root, `none` maps the guest's writes to the invoking user.
    security = "passthrough" if host_is_root else "none"
    return [
        QEMU_PROGRAM,
        "-accel",
        config.accel,
        "-cpu",
        config.cpu_model,
        "-smp",
        str(config.cpus),
        "-m",
        str(config.memory_mib),
        "-nodefaults",
        "-no-user-config",
        "-display",
        "none",
        "-vga",
        "none",
        "-serial",
        "stdio",
        "-monitor",
        "none",
        "-no-reboot",
        "-net",
        "none",
        "-kernel",
        str(image.kernel),
        "-initrd",
        str(image.initramfs),
        "-append",
        kernel_cmdline(run_dir=run_dir, channels=channels),
        "-virtfs",
        f"local,path=/,mount_tag=host,security_model={security},multidevs=remap",
    ]


def run_vm(
    cmd: Sequence[str],
    *,
    cwd: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    cache_dir: Path | None = None,
    channels: Sequence[str] = DEFAULT_CHANNELS,
    config: VmConfig | None = None,
    out: BinaryIO | None = None,
    stdout_is_tty: bool | None = None,
    progress: Progress = stderr_progress,
) -> VmRunResult:
    """Boot the VM, run `cmd` in `cwd` with `env` (see guest_environment), stream output to `out`."""
    if not cmd:
        raise VcanError("no command given to run in the VM")
    require_vm_tools()
    image = ensure_image(cache_dir, progress=progress)
    out = out if out is not None else sys.stdout.buffer
    if stdout_is_tty is None:
        stdout_is_tty = out.isatty()
    cwd_s = os.path.abspath(os.fspath(cwd) if cwd is not None else os.getcwd())
    nonce = secrets.token_hex(8)
    run_dir = tempfile.mkdtemp(prefix="ddmr-vcan-run-", dir="/tmp")
    try:
        Path(run_dir, "run.sh").write_text(
            run_script(
                argv=list(cmd),
                cwd=cwd_s,
                env=env if env is not None else guest_environment(os.environ),
                nonce=nonce,
                run_dir=run_dir,
                stdout_is_tty=stdout_is_tty,
            )
        )
        argv = qemu_command(
            image=image,
            run_dir=run_dir,
            channels=channels,
            config=config or VmConfig(),
            host_is_root=os.geteuid() == 0,
        )
        progress(
            f"booting VM (kernel {image.kernel_version}, {image.boot_protocol} boot, TCG, timeout {timeout_s:g} s)"
        )
        return _supervise(
            argv, nonce=nonce, timeout_s=timeout_s, out=out, run_dir=run_dir, progress=progress
        )
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)


def _supervise(
    argv: list[str],
    *,
    nonce: str,
    timeout_s: float,
    out: BinaryIO,
    run_dir: str,
    progress: Progress,
) -> VmRunResult:
    demux = ConsoleDemux(nonce)
    stderr_path = Path(run_dir, "qemu.stderr")
    t0 = time.monotonic()
    t_begin: float | None = None
    t_end: float | None = None
    timed_out = False
    with open(stderr_path, "wb") as qemu_err:
        proc = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=qemu_err
        )
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        sel = selectors.DefaultSelector()
        sel.register(fd, selectors.EVENT_READ)
        try:
            while True:
                remaining = t0 + timeout_s - time.monotonic()
                if remaining <= 0:
                    timed_out = True
                    break
                if not sel.select(timeout=min(remaining, 1.0)):
                    continue
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                data = demux.feed(chunk)
                if demux.started and t_begin is None:
                    t_begin = time.monotonic()
                    progress(f"guest up after {t_begin - t0:.1f} s; command output follows")
                if data:
                    out.write(data)
                    out.flush()
                if demux.finished and t_end is None:
                    t_end = time.monotonic()
        finally:
            sel.close()
            if timed_out:
                proc.kill()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            proc.stdout.close()
    rest = demux.flush()
    if rest:
        out.write(rest)
        out.flush()
    total = time.monotonic() - t0
    boot_s = None if t_begin is None else t_begin - t0
    command_s = None if t_begin is None or t_end is None else t_end - t_begin
    boot_log = demux.boot_log.decode("utf-8", "replace")
    if timed_out and not demux.finished:
        where = (
            "while the command ran" if demux.started else "before the command started (boot hung)"
        )
        return VmRunResult(
            rc=EXIT_TIMEOUT,
            timed_out=True,
            failure=f"guest killed after the {timeout_s:g} s timeout {where}",
            boot_s=boot_s,
            command_s=None,
            total_s=total,
            boot_log=boot_log,
        )
    if demux.rc is not None:
        progress(
            f"command exited {demux.rc} after {command_s or 0.0:.1f} s; VM total {total:.1f} s"
        )
        return VmRunResult(
            rc=demux.rc,
            timed_out=False,
            failure=None,
            boot_s=boot_s,
            command_s=command_s,
            total_s=total,
            boot_log=boot_log,
        )
    rc_file = Path(
        run_dir, "rc"
    )  # console lost the END marker but the guest wrote the status over 9p
    if rc_file.is_file() and rc_file.read_text().strip().isdigit():
        return VmRunResult(
            rc=int(rc_file.read_text()),
            timed_out=False,
            failure=None,
            boot_s=boot_s,
            command_s=command_s,
            total_s=total,
            boot_log=boot_log,
        )
    qemu_stderr = stderr_path.read_text(errors="replace").strip()
    reason = demux.failure or (
        f"QEMU exited with status {proc.returncode}" + (f": {qemu_stderr}" if qemu_stderr else "")
    )
    if demux.failure is None and not demux.started:
        reason += " before the command started"
    return VmRunResult(
        rc=EXIT_VM_FAILED,
        timed_out=False,
        failure=reason,
        boot_s=boot_s,
        command_s=None,
        total_s=total,
        boot_log=boot_log,
    )


def run_in_vm(
    cmd: Sequence[str],
    *,
    cwd: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    cache_dir: Path | None = None,
    channels: Sequence[str] = DEFAULT_CHANNELS,
    progress: Progress = stderr_progress,
) -> int:
    """run_vm, reporting failures and timeouts on stderr; returns the exit status to use."""
    res = run_vm(
        cmd,
        cwd=cwd,
        env=env,
        timeout_s=timeout_s,
        cache_dir=cache_dir,
        channels=channels,
        progress=progress,
    )
    if res.failure is not None:
        print(f"ddmr vcan run: error: {res.failure}", file=sys.stderr)
        if not res.timed_out or not res.boot_s:
            tail = "\n".join(res.boot_log.strip().splitlines()[-15:])
            if tail:
                print(
                    f"ddmr vcan run: last console lines before the command:\n{tail}",
                    file=sys.stderr,
                )
    return res.rc
