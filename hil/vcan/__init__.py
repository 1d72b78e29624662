"""Real SocketCAN vcan everywhere: natively where the kernel has it, else in a throwaway QEMU VM.

Public API (the CLI `ddmr vcan` and CI call these):
- native_vcan_available(channel) -> bool; bring_up_native(channel) -> NativeVcanResult
- run_in_vm(cmd, *, cwd, env, timeout_s, cache_dir, channels) -> int (prints failures)
- run_vm(...) -> VmRunResult (timings, failure reason, boot log)
- run_with_vcan(cmd, *, ..., force_vm) -> int: native if the channels are (or can be
  brought) up, else the VM
- ensure_image(cache_dir) -> VmImage; load_image(cache_dir) -> VmImage | None
- missing_vm_tools() -> {program: apt package}; install_vm_packages()
"""

from __future__ import annotations

from hil.vcan.errors import MissingToolsError, VcanError
from hil.vcan.image import VmImage, cache_size_bytes, default_cache_dir, ensure_image, load_image
from hil.vcan.native import (
    NativeVcanResult,
    NativeVcanStatus,
    bring_up_native,
    kernel_has_can,
    native_vcan_available,
)
from hil.vcan.runner import run_native, run_with_vcan
from hil.vcan.tools import VM_APT_PACKAGES, install_vm_packages, missing_vm_tools, require_vm_tools
from hil.vcan.vm import (
    DEFAULT_CHANNELS,
    DEFAULT_TIMEOUT_S,
    EXIT_TIMEOUT,
    EXIT_VM_FAILED,
    GUEST_MARK_ENV,
    VmConfig,
    VmRunResult,
    guest_environment,
    run_in_vm,
    run_vm,
)

__all__ = [
    "DEFAULT_CHANNELS",
    "DEFAULT_TIMEOUT_S",
    "EXIT_TIMEOUT",
    "EXIT_VM_FAILED",
    "GUEST_MARK_ENV",
    "VM_APT_PACKAGES",
    "MissingToolsError",
    "NativeVcanResult",
    "NativeVcanStatus",
    "VcanError",
    "VmConfig",
    "VmImage",
    "VmRunResult",
    "bring_up_native",
    "cache_size_bytes",
    "default_cache_dir",
    "ensure_image",
    "guest_environment",
    "install_vm_packages",
    "kernel_has_can",
    "load_image",
    "missing_vm_tools",
    "native_vcan_available",
    "require_vm_tools",
    "run_in_vm",
    "run_native",
    "run_vm",
    "run_with_vcan",
]
