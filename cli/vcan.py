"""`ddmr vcan up|run|status|setup`: real SocketCAN vcan natively, or in a throwaway QEMU VM.

Exit codes: `up` returns NativeVcanStatus (0 up, 1 failed, 3 needs root, 4 no CAN in this
kernel); `run` returns the command's status, 124 when the timeout killed it, 125 when the VM
(or its tools/image) could not run it.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from common.errors import ConfigError


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "vcan", help="real SocketCAN vcan0: natively, or in a throwaway QEMU VM"
    )
    sub = p.add_subparsers(dest="vcan_command", required=True)

    up = sub.add_parser(
        "up", help="bring up vcan natively (modprobe vcan; ip link add/set up); needs root"
    )
    up.add_argument("--channel", default="vcan0", help="interface name (default vcan0)")
    up.set_defaults(func=_up)

    run = sub.add_parser(
        "run",
        help="run CMD where vcan is real: on the host if it can be, else inside a QEMU VM",
        description="Run CMD with real vcan channels. Use `--` before CMD.",
    )
    run.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="kill the command/VM after S seconds (default 900)",
    )
    run.add_argument(
        "--cache",
        type=Path,
        default=None,
        metavar="DIR",
        help="VM image cache (default ~/.cache/ddmr-hil/vcan-vm or $DDMR_VCAN_CACHE)",
    )
    run.add_argument(
        "--channel",
        action="append",
        default=None,
        help="vcan interface to create (repeatable; default vcan0)",
    )
    run.add_argument(
        "--vm", action="store_true", help="always use the VM, even where native vcan works"
    )
    run.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="NAME[=VALUE]",
        help="carry one more variable into the command",
    )
    run.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    run.add_argument("cmd", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    run.set_defaults(func=_run)

    status = sub.add_parser("status", help="native vcan availability, VM tools, cache state")
    status.add_argument("--cache", type=Path, default=None, metavar="DIR", help="VM image cache to report on")
    status.add_argument("--channel", default="vcan0", help="interface to look for (default vcan0)")
    status.set_defaults(func=_status)

    setup = sub.add_parser(
        "setup", help="apt-get install the VM's packages (root) and build the VM image cache"
    )
    setup.add_argument("--cache", type=Path, default=None, metavar="DIR", help="where to build the VM image cache")
    setup.add_argument("--no-apt", action="store_true", help="only build the image cache")
    setup.set_defaults(func=_setup)


def parse_env_options(items: list[str]) -> dict[str, str]:
    """`--env NAME=VALUE` sets NAME; `--env NAME` carries the host's value (must be set)."""
    env: dict[str, str] = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not name.isidentifier():
            raise ConfigError("--env", item, "NAME or NAME=VALUE with NAME a variable name")
        if not eq:
            if name not in os.environ:
                raise ConfigError(
                    "--env", item, "a variable set in this environment (or NAME=VALUE)"
                )
            value = os.environ[name]
        env[name] = value
    return env


def command_from_args(cmd: list[str]) -> list[str]:
    """The command after `--` (argparse REMAINDER keeps the `--` on some Python versions)."""
    if cmd and cmd[0] == "--":
        cmd = cmd[1:]
    if not cmd:
        raise ConfigError(
            "CMD", "", "a command after `--`, e.g. `ddmr vcan run -- python -m pytest -m vcan`"
        )
    return cmd


def _up(args: argparse.Namespace) -> int:
    from hil.vcan import bring_up_native
    from hil.vcan.guest import check_channel

    res = bring_up_native(check_channel(args.channel))
    print(f"ddmr vcan up: {res.message}", file=sys.stdout if res.status == 0 else sys.stderr)
    return int(res.status)


def _run(args: argparse.Namespace) -> int:
    from hil.vcan import (
        DEFAULT_CHANNELS,
        DEFAULT_TIMEOUT_S,
        EXIT_VM_FAILED,
        VcanError,
        run_with_vcan,
    )
    from hil.vcan.guest import check_channel
    from hil.vcan.image import stderr_progress

    cmd = command_from_args(args.cmd)
    timeout_s = DEFAULT_TIMEOUT_S if args.timeout is None else args.timeout
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise ConfigError("--timeout", args.timeout, "a finite number of seconds > 0")
    channels = tuple(check_channel(c) for c in (args.channel or DEFAULT_CHANNELS))
    extra_env = parse_env_options(args.env)
    try:
        return run_with_vcan(
            cmd,
            cwd=os.getcwd(),
            extra_env=extra_env,
            timeout_s=timeout_s,
            cache_dir=args.cache,
            channels=channels,
            force_vm=args.vm,
            progress=(lambda _m: None) if args.quiet else stderr_progress,
        )
    except VcanError as exc:  # not exit 2: that could be the command's own status
        print(f"ddmr vcan run: error: {exc}", file=sys.stderr)
        return EXIT_VM_FAILED


def _status(args: argparse.Namespace) -> int:
    from hil.vcan import (
        cache_size_bytes,
        default_cache_dir,
        kernel_has_can,
        load_image,
        missing_vm_tools,
        native_vcan_available,
    )
    from hil.vcan.tools import qemu_version

    cache = args.cache or default_cache_dir()
    img = load_image(cache)
    missing = missing_vm_tools()
    lines = [
        f"kernel SocketCAN:   {'yes' if kernel_has_can() else 'no (socket(AF_CAN) fails)'}",
        f"native {args.channel}:       {'up' if native_vcan_available(args.channel) else 'not available'}",
        f"root:               {'yes' if os.geteuid() == 0 else 'no'}",
        f"qemu:               {qemu_version() or 'missing (apt package qemu-system-x86)'}",
        "VM tools:           "
        + (
            "all present"
            if not missing
            else "missing " + ", ".join(f"{k} (apt: {v})" for k, v in missing.items())
        ),
        f"cache dir:          {cache}",
        "VM image:           "
        + (
            f"ready: {img.kernel_package}, {cache_size_bytes(cache) / 1e6:.1f} MB on disk, built in {img.build_time_s:.1f} s"
            if img
            else "not built (first `ddmr vcan run` or `ddmr vcan setup` downloads ~70 MB)"
        ),
    ]
    print("\n".join(lines))
    return 0


def _setup(args: argparse.Namespace) -> int:
    from hil.vcan import VM_APT_PACKAGES, ensure_image, install_vm_packages, missing_vm_tools
    from hil.vcan.image import stderr_progress

    if not args.no_apt and missing_vm_tools():
        stderr_progress("apt-get installing " + " ".join(VM_APT_PACKAGES))
        install_vm_packages()
    img = ensure_image(args.cache, progress=stderr_progress)
    print(f"ddmr vcan setup: VM image ready in {img.cache_dir} ({img.kernel_package})")
    return 0
