"""Run a command with vcan available: on the host when its kernel can, else inside the VM."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from hil.vcan.image import Progress, stderr_progress
from hil.vcan.native import NativeVcanStatus, bring_up_native, native_vcan_available
from hil.vcan.vm import (
    DEFAULT_CHANNELS,
    DEFAULT_TIMEOUT_S,
    EXIT_TIMEOUT,
    guest_environment,
    run_in_vm,
)


def native_channels_ready(channels: Sequence[str]) -> bool:
    """True when every channel is usable on the host, bringing each up first where allowed."""
    for ch in channels:
        if not native_vcan_available(ch) and bring_up_native(ch).status != NativeVcanStatus.UP:
            return False
    return True


def run_native(
    cmd: Sequence[str],
    *,
    cwd: str | os.PathLike[str] | None,
    env: Mapping[str, str] | None,
    timeout_s: float,
) -> int:
    """Run `cmd` on the host; EXIT_TIMEOUT (with a message) when it outlives `timeout_s`."""
    try:
        return subprocess.run(
            list(cmd),
            cwd=cwd,
            env=None if env is None else dict(env),
            timeout=timeout_s,
            check=False,
        ).returncode
    except subprocess.TimeoutExpired:
        print(
            f"ddmr vcan run: error: command killed after the {timeout_s:g} s timeout",
            file=sys.stderr,
        )
        return EXIT_TIMEOUT
    except FileNotFoundError:
        print(f"ddmr vcan run: error: command not found: {cmd[0]}", file=sys.stderr)
        return 127


def run_with_vcan(
    cmd: Sequence[str],
    *,
    cwd: str | os.PathLike[str] | None = None,
    extra_env: Mapping[str, str] | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    cache_dir: Path | None = None,
    channels: Sequence[str] = DEFAULT_CHANNELS,
    force_vm: bool = False,
    progress: Progress = stderr_progress,
) -> int:
    """Exit status of `cmd` run where `channels` are real vcan interfaces (host first, else VM)."""
    if not force_vm and native_channels_ready(channels):
        progress(f"{', '.join(channels)} up natively; running on the host")
        return run_native(
            cmd, cwd=cwd, env={**os.environ, **(extra_env or {})}, timeout_s=timeout_s
        )
    env = guest_environment(os.environ, extra_env)
    return run_in_vm(
        cmd,
        cwd=cwd,
        env=env,
        timeout_s=timeout_s,
        cache_dir=cache_dir,
        channels=channels,
        progress=progress,
    )
