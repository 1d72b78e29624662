"""hil.vcan: module ordering, initramfs, guest scripts, console demux, CLI, and (marked vcanvm) a real VM.

The pure parts run everywhere in well under a second each. The `vcanvm` tests boot a real
QEMU guest (~6 s boot under TCG, ~15-30 s per test); they run only when selected with
`-m vcanvm` and never inside the guest itself.
"""

from __future__ import annotations

import argparse
import io
import os
import re
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cli import vcan as cli_vcan
from common.errors import ConfigError
from hil.vcan import cpio, kmod
from hil.vcan.console import ConsoleDemux
from hil.vcan.errors import MissingToolsError, VcanError
from hil.vcan.guest import begin_marker, check_channel, init_script, kernel_cmdline, run_script
from hil.vcan.image import build_initramfs, parse_apt_depends
from hil.vcan.native import (
    NativeVcanResult,
    NativeVcanStatus,
    bring_up_native,
    kernel_has_can,
    native_vcan_available,
)
from hil.vcan.runner import run_native, run_with_vcan
from hil.vcan.tools import elf_is_static, missing_vm_tools, require_vm_tools
from hil.vcan.vm import (
    EXIT_TIMEOUT,
    EXIT_VM_FAILED,
    GUEST_MARK_ENV,
    VmConfig,
    guest_environment,
    qemu_command,
)

ROOT = Path(__file__).resolve().parents[2]

# --- module ordering --------------------------------------------------------------------

# The dependency structure of Debian bookworm's 6.1 kernel for the guest's modules, as
# modules.dep lines (read from the real package's .modinfo sections).
BOOKWORM_DEP = """\
kernel/fs/9p/9p.ko: kernel/net/9p/9pnet.ko kernel/fs/fscache/fscache.ko kernel/fs/netfs/netfs.ko
kernel/net/9p/9pnet.ko:
kernel/net/9p/9pnet_virtio.ko: kernel/drivers/virtio/virtio.ko kernel/net/9p/9pnet.ko kernel/drivers/virtio/virtio_ring.ko
kernel/net/can/can.ko:
kernel/net/can/can-bcm.ko: kernel/net/can/can.ko
kernel/drivers/net/can/dev/can-dev.ko:
kernel/net/can/can-raw.ko: kernel/net/can/can.ko
kernel/fs/fscache/fscache.ko: kernel/fs/netfs/netfs.ko
kernel/fs/netfs/netfs.ko:
kernel/drivers/net/can/vcan.ko: kernel/drivers/net/can/dev/can-dev.ko
kernel/drivers/virtio/virtio.ko: kernel/drivers/virtio/virtio_ring.ko
kernel/drivers/virtio/virtio_pci.ko: kernel/drivers/virtio/virtio_ring.ko kernel/drivers/virtio/virtio_pci_modern_dev.ko kernel/drivers/virtio/virtio_pci_legacy_dev.ko kernel/drivers/virtio/virtio.ko
kernel/drivers/virtio/virtio_pci_legacy_dev.ko:
kernel/drivers/virtio/virtio_pci_modern_dev.ko:
kernel/drivers/virtio/virtio_ring.ko:
kernel/drivers/net/can/slcan/slcan.ko: kernel/drivers/net/can/dev/can-dev.ko
"""


@pytest.mark.parametrize(
    ("path", "name"),
    [
        ("kernel/net/can/can-raw.ko", "can_raw"),
        ("can-bcm.ko.xz", "can_bcm"),
        ("kernel/fs/9p/9p.ko.gz", "9p"),
        ("virtio_pci", "virtio_pci"),
    ],
)
def test_module_name_is_canonical(path: str, name: str) -> None:
    assert kmod.module_name(path) == name


def test_load_order_puts_every_module_after_its_dependencies() -> None:
    deps = kmod.dependency_closure(
        kmod.GUEST_MODULES, depends_of=kmod.parse_modules_dep(BOOKWORM_DEP)
    )
    order = kmod.load_order(deps)
    assert "slcan" not in order  # not wanted, not needed
    assert set(order) == set(kmod.GUEST_MODULES) | {
        "can_dev", "netfs", "fscache", "9pnet", "virtio", "virtio_ring",
        "virtio_pci_modern_dev", "virtio_pci_legacy_dev",
    }  # fmt: skip
    pos = {m: i for i, m in enumerate(order)}
    for mod, needs in deps.items():
        for dep in needs:
            assert pos[dep] < pos[mod], (dep, mod, order)


def test_builtin_modules_are_left_out_of_the_order() -> None:
    builtin = kmod.parse_builtin(
        "kernel/drivers/virtio/virtio.ko\nkernel/drivers/virtio/virtio_ring.ko\n"
    )
    deps = kmod.dependency_closure(
        ["virtio_pci", "9pnet_virtio"],
        depends_of=kmod.parse_modules_dep(BOOKWORM_DEP),
        builtin=builtin,
    )
    assert "virtio" not in deps and "virtio_ring" not in deps
    assert kmod.load_order(deps)[-1] in {"virtio_pci", "9pnet_virtio"}


def test_modules_dep_roundtrip() -> None:
    parsed = kmod.parse_modules_dep(BOOKWORM_DEP)
    paths = {
        kmod.module_name(line.split(":")[0]): line.split(":")[0]
        for line in BOOKWORM_DEP.splitlines()
    }
    assert kmod.parse_modules_dep(kmod.format_modules_dep(paths, parsed)) == parsed


def test_missing_module_and_cycle_are_reported() -> None:
    with pytest.raises(VcanError, match="'vcan' is neither"):
        kmod.dependency_closure(["vcan"], depends_of={"can": []})
    with pytest.raises(VcanError, match="cycle"):
        kmod.load_order({"a": ["b"], "b": ["a"]})
    with pytest.raises(VcanError, match="not available"):
        kmod.load_order({"a": ["zz"]})
    with pytest.raises(VcanError, match="malformed"):
        kmod.parse_modules_dep("kernel/a.ko kernel/b.ko\n")


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc to build an ELF object")
def test_depends_read_from_a_real_elf_modinfo_section(tmp_path: Path) -> None:
    # A kernel module's .modinfo is a run of "key=value\0" strings; gcc makes a real ELF with one.
    src = tmp_path / "fake.c"
    src.write_text(
        '__attribute__((section(".modinfo"), used)) static const char a[] = "license=GPL";\n'
        '__attribute__((section(".modinfo"), used)) static const char b[] = "depends=can-dev,virtio_ring";\n'
        '__attribute__((section(".modinfo"), used)) static const char c[] = "alias=rtnl-link-vcan";\n'
        "int f(void) { return 1; }\n"
    )
    ko = tmp_path / "fake.ko"
    subprocess.run(["gcc", "-c", "-o", str(ko), str(src)], check=True)
    assert kmod.read_depends(ko) == ["can_dev", "virtio_ring"]
    assert kmod.modinfo_from_elf(ko.read_bytes())["alias"] == ["rtnl-link-vcan"]


def test_modinfo_rejects_non_elf() -> None:
    with pytest.raises(VcanError, match="not an ELF64"):
        kmod.modinfo_from_elf(b"#!/bin/sh\n" + b"\0" * 64)


# --- initramfs --------------------------------------------------------------------------


def _parse_newc(data: bytes) -> list[tuple[str, int, bytes, tuple[int, int]]]:
    """Independent reader of newc (name, mode, data, rdev) used to check the writer."""
    out = []
    off = 0
    while True:
        assert data[off : off + 6] == b"070701", off
        f = [int(data[off + 6 + 8 * i : off + 14 + 8 * i], 16) for i in range(13)]
        mode, filesize, rdevmaj, rdevmin, namesize = f[1], f[6], f[9], f[10], f[11]
        name_start = off + 110
        name = data[name_start : name_start + namesize - 1].decode()
        assert data[name_start + namesize - 1] == 0
        data_start = (name_start + namesize + 3) & ~3
        body = data[data_start : data_start + filesize]
        off = (data_start + filesize + 3) & ~3
        if name == "TRAILER!!!":
            assert off == len(data)
            return out
        out.append((name, mode, body, (rdevmaj, rdevmin)))


def test_initramfs_has_init_busybox_console_and_modules_in_order() -> None:
    mods = [("can", b"\x7fELF-can"), ("can_raw", b"\x7fELF-raw"), ("vcan", b"\x7fELF-vcan!")]
    archive = build_initramfs(busybox=b"\x7fELF-busybox", modules=mods)
    entries = {name: (mode, body, rdev) for name, mode, body, rdev in _parse_newc(archive)}
    assert stat.S_ISCHR(entries["dev/console"][0]) and entries["dev/console"][2] == (5, 1)
    assert entries["bin/busybox"][1] == b"\x7fELF-busybox" and entries["bin/busybox"][0] & 0o111
    assert stat.S_ISLNK(entries["bin/sh"][0]) and entries["bin/sh"][1] == b"busybox"
    assert entries["lib/modules/vcan.ko"][1] == b"\x7fELF-vcan!"
    init = entries["init"][1].decode()
    assert init.startswith("#!/bin/busybox sh\n") and entries["init"][0] & 0o111
    lines = [ln for ln in init.splitlines() if ln.startswith("insmod ")]
    assert [ln.split()[1] for ln in lines] == [
        "/lib/modules/can.ko",
        "/lib/modules/can_raw.ko",
        "/lib/modules/vcan.ko",
    ]
    assert build_initramfs(busybox=b"\x7fELF-busybox", modules=mods) == archive  # reproducible


@pytest.mark.skipif(
    shutil.which("cpio") is None,
    reason="GNU cpio not installed (only used as an independent reader)",
)
def test_newc_archive_is_read_by_gnu_cpio(tmp_path: Path) -> None:
    archive = cpio.newc_archive(
        [
            cpio.dir_entry("bin"),
            cpio.file_entry("bin/x", b"abc", executable=True),
            cpio.symlink_entry("bin/y", "x"),
        ]
    )
    res = subprocess.run(
        ["cpio", "-idm", "--quiet"], input=archive, cwd=tmp_path, capture_output=True, check=True
    )
    assert res.returncode == 0
    assert (tmp_path / "bin/x").read_bytes() == b"abc" and os.access(tmp_path / "bin/x", os.X_OK)
    assert os.readlink(tmp_path / "bin/y") == "x"


def test_cpio_rejects_absolute_paths() -> None:
    with pytest.raises(ValueError, match="relative"):
        cpio.newc_archive([cpio.file_entry("/init", b"")])


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc to link an ELF executable")
def test_vmlinux_extraction_and_pvh_note(tmp_path: Path) -> None:
    import gzip
    import lzma

    from hil.vcan.image import elf_has_pvh_note, extract_vmlinux

    # A linked ELF with the Xen PHYS32_ENTRY note (type 18) that QEMU looks for, and one without.
    src = tmp_path / "k.c"
    src.write_text(
        "struct note { unsigned namesz, descsz, type; char name[4]; unsigned desc; };\n"
        '__attribute__((section(".note.Xen"), used, aligned(4)))\n'
        'static const struct note n = {4, 4, 18, "Xen", 0x1000000};\n'
        "void _start(void) { for (;;) {} }\n"
    )
    plain = tmp_path / "p.c"
    plain.write_text("void _start(void) { for (;;) {} }\n")
    for c in (src, plain):
        subprocess.run(
            ["gcc", "-nostdlib", "-static", "-o", str(c.with_suffix("")), str(c)], check=True
        )
    elf = (tmp_path / "k").read_bytes()
    assert elf_has_pvh_note(elf)
    assert not elf_has_pvh_note((tmp_path / "p").read_bytes())
    # A bzImage is set-up code followed by the compressed kernel; a false magic comes first here.
    setup = b"MZ" + b"\0" * 500 + b"\xfd7zXZ\x00 not a stream" + b"\x1f\x8b\x08 nor this"
    assert extract_vmlinux(setup + lzma.compress(elf, format=lzma.FORMAT_XZ) + b"\0" * 64) == elf
    assert extract_vmlinux(setup + gzip.compress(elf) + b"trailer") == elf
    assert extract_vmlinux(setup) is None


# --- guest scripts and console ------------------------------------------------------------


def _run_guest_script(
    tmp_path: Path, argv: list[str], env: dict[str, str], *, tty: bool, cwd: Path
) -> tuple[bytes, int | None]:
    """Run the generated per-run script with the host's /bin/sh (as the guest does, in its chroot)."""
    nonce = "0123abcd"
    script = tmp_path / "run.sh"
    script.write_text(
        run_script(
            argv=argv, cwd=str(cwd), env=env, nonce=nonce, run_dir=str(tmp_path), stdout_is_tty=tty
        )
    )
    # stdout and stderr share one stream, as both go to the guest's serial console
    res = subprocess.run(
        ["env", "-i", "/bin/sh", str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        check=False,
    )
    demux = ConsoleDemux(nonce)
    out = demux.feed(b"SeaBIOS noise\r\n[    0.1] kernel noise\r\n" + res.stdout) + demux.flush()
    return out, demux.rc


@pytest.mark.parametrize("tty", [True, False])
def test_run_script_carries_env_cwd_and_exit_status(tmp_path: Path, tty: bool) -> None:
    work = tmp_path / "work dir"
    work.mkdir()
    env = {"FOO": "a b'c$HOME", "PATH": os.environ["PATH"], "bad-name": "dropped"}
    out, rc = _run_guest_script(
        tmp_path,
        ["sh", "-c", 'echo "foo=$FOO"; pwd; echo "bad=${bad_name-unset}"; exit 3'],
        env,
        tty=tty,
        cwd=work,
    )
    assert rc == 3
    assert out.decode().splitlines() == ["foo=a b'c$HOME", str(work), "bad=unset"]
    assert (tmp_path / "rc").read_text().strip() == "3"


def test_run_script_reports_missing_cwd(tmp_path: Path) -> None:
    out, rc = _run_guest_script(
        tmp_path, ["true"], {"PATH": os.environ["PATH"]}, tty=False, cwd=tmp_path / "gone"
    )
    assert rc == EXIT_VM_FAILED
    assert b"does not exist in the guest" in out


def test_init_script_reads_cmdline_and_powers_off() -> None:
    text = init_script(module_files=["/lib/modules/can.ko"])
    assert "ddmr.dir=*" in text and "ddmr.channels=*" in text
    assert "type vcan" in text and "mount -t 9p" in text
    assert text.rstrip().endswith("poweroff -f")


def test_kernel_cmdline_quiet_and_checked() -> None:
    line = kernel_cmdline(run_dir="/tmp/ddmr-vcan-run-x1", channels=["vcan0", "vcan1"])
    assert "quiet" in line and "loglevel=0" in line and "console=ttyS0" in line
    assert "ddmr.dir=/tmp/ddmr-vcan-run-x1" in line and "ddmr.channels=vcan0,vcan1" in line
    with pytest.raises(ValueError, match="absolute path"):
        kernel_cmdline(run_dir="/tmp/a b", channels=["vcan0"])
    with pytest.raises(ConfigError, match="channel"):
        check_channel("vcan0; reboot")


def test_console_demux_is_independent_of_chunking() -> None:
    nonce = "feedbeef"
    body = b"line 1\n@@DDMR-VCAN-END 00000000 rc=9@@ not ours\npartial @@DDMR-VCAN-EN"
    stream = (
        b"boot\r\nnoise\r\n"
        + begin_marker(nonce).encode()
        + b"\n"
        + body
        + b"@@DDMR-VCAN-END feedbeef rc=42@@\r\nreboot: Power down\r\n"
    )
    for split in range(1, len(stream)):
        d = ConsoleDemux(nonce)
        got = d.feed(stream[:split]) + d.feed(stream[split:]) + d.flush()
        assert (got, d.rc) == (body, 42), split
        assert bytes(d.boot_log) == b"boot\r\nnoise\r\n"
    d = ConsoleDemux(nonce)
    got = b"".join(d.feed(stream[i : i + 1]) for i in range(len(stream)))
    assert (got, d.rc) == (body, 42)


def test_console_demux_reports_init_failure_and_missing_end() -> None:
    d = ConsoleDemux("n1")
    assert d.feed(b"x\r\n@@DDMR-VCAN-FAIL mount of the host's / over 9p@@\r\n") == b""
    assert d.failure == "mount of the host's / over 9p" and not d.started and d.rc is None
    d = ConsoleDemux("n1")
    assert d.feed(begin_marker("n1").encode() + b"\nout") + d.flush() == b"out"
    assert d.started and d.rc is None


# --- host side: environment, qemu argv, tools, CLI ----------------------------------------


def test_guest_environment_carries_what_tests_need_only() -> None:
    host = {
        "PATH": "/v/bin:/usr/bin",
        "HOME": "/root",
        "CI": "true",
        "PYTHONPATH": "/x",
        "DDMR_SEED": "7",
        "AWS_SECRET": "s",
        "SSH_AUTH_SOCK": "/s",
    }
    env = guest_environment(host, {"EXTRA": "1"})
    assert env == {
        "PATH": "/v/bin:/usr/bin",
        "HOME": "/root",
        "CI": "true",
        "PYTHONPATH": "/x",
        "DDMR_SEED": "7",
        "EXTRA": "1",
        GUEST_MARK_ENV: "1",
    }


def test_qemu_command_uses_tcg_cpu_max_and_shares_root_over_9p(tmp_path: Path) -> None:
    from hil.vcan.image import VmImage

    img = VmImage(
        cache_dir=tmp_path, kernel_package="linux-image-6.1.0-58-amd64", kernel_version="6.1.0-58-amd64",
        kernel=tmp_path / "vmlinux", boot_protocol="pvh", initramfs=tmp_path / "initramfs.cpio", modules=("can",),
        deb_size_bytes=1, build_time_s=1.0,
    )  # fmt: skip
    argv = qemu_command(
        image=img, run_dir="/tmp/r", channels=["vcan0"], config=VmConfig(), host_is_root=True
    )
    joined = " ".join(argv)
    for part in (
        "-accel tcg",
        "-cpu max",
        "-smp 2",
        "-m 2048",
        "-no-reboot",
        "-net none",
        "-serial stdio",
    ):
        assert part in joined
    assert "local,path=/,mount_tag=host,security_model=passthrough,multidevs=remap" in argv
    argv_user = qemu_command(
        image=img, run_dir="/tmp/r", channels=["vcan0"], config=VmConfig(), host_is_root=False
    )
    assert any("security_model=none" in a for a in argv_user)


def test_parse_apt_depends() -> None:
    text = "linux-image-amd64\n  Depends: linux-image-6.1.0-58-amd64\n"
    assert parse_apt_depends(text) == "linux-image-6.1.0-58-amd64"
    with pytest.raises(VcanError, match="apt-get update"):
        parse_apt_depends("linux-image-amd64\n")


def test_missing_tools_name_the_apt_packages(tmp_path: Path) -> None:
    missing = missing_vm_tools(path=str(tmp_path))  # an empty directory as $PATH
    assert missing["qemu-system-x86_64"] == "qemu-system-x86"
    assert missing["busybox (static)"] == "busybox-static"
    with pytest.raises(MissingToolsError) as err:
        require_vm_tools(path=str(tmp_path))
    assert "apt-get install --no-install-recommends" in str(err.value)
    assert "qemu-system-x86" in str(err.value) and "busybox-static" in str(err.value)
    assert "ddmr vcan setup" in str(err.value)


def test_dynamic_executable_is_not_static_busybox() -> None:
    assert not elf_is_static(Path(sys.executable).resolve().read_bytes()[:65536])
    assert not elf_is_static(b"#!/bin/sh\n")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ddmr")
    cli_vcan.register(p.add_subparsers(dest="command", required=True))
    return p


def test_cli_run_arguments() -> None:
    args = _parser().parse_args(
        [
            "vcan",
            "run",
            "--timeout",
            "5",
            "--channel",
            "vcan1",
            "--vm",
            "--",
            "python",
            "-m",
            "pytest",
            "-m",
            "vcan",
        ]
    )
    assert args.timeout == 5.0 and args.channel == ["vcan1"] and args.vm
    assert cli_vcan.command_from_args(args.cmd) == ["python", "-m", "pytest", "-m", "vcan"]
    with pytest.raises(ConfigError, match="CMD"):
        cli_vcan.command_from_args(["--"])


def test_cli_env_options(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DDMR_T_X", "42")
    assert cli_vcan.parse_env_options(["DDMR_T_X", "A=b=c"]) == {"DDMR_T_X": "42", "A": "b=c"}
    monkeypatch.delenv("DDMR_T_UNSET", raising=False)
    with pytest.raises(ConfigError, match="--env"):
        cli_vcan.parse_env_options(["DDMR_T_UNSET"])
    with pytest.raises(ConfigError, match="--env"):
        cli_vcan.parse_env_options(["1BAD=x"])


def test_cli_run_without_qemu_says_which_packages(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # A $PATH with the real apt and dpkg tools but no QEMU.
    for prog in ("apt-get", "apt-cache", "dpkg-deb"):
        exe = shutil.which(prog)
        if exe is None:
            pytest.skip(f"{prog} not installed (not a Debian host)")
        (tmp_path / prog).symlink_to(exe)
    monkeypatch.setenv("PATH", str(tmp_path))
    args = _parser().parse_args(["vcan", "run", "--vm", "--quiet", "--", "true"])
    assert args.func(args) == EXIT_VM_FAILED
    err = capsys.readouterr().err
    assert re.search(
        r"missing host tools: [^;]*qemu-system-x86_64[^;]*; install them with "
        r"`apt-get install --no-install-recommends [^`]*qemu-system-x86[ `]",
        err,
    ), err


@pytest.mark.skipif(
    kernel_has_can(), reason="this kernel has SocketCAN: `vcan up` would change the host"
)
def test_cli_up_without_kernel_can_points_to_the_vm(capsys: pytest.CaptureFixture[str]) -> None:
    args = _parser().parse_args(["vcan", "up"])
    assert args.func(args) == NativeVcanStatus.NO_KERNEL_CAN == 4
    assert "ddmr vcan run -- CMD" in capsys.readouterr().err
    assert bring_up_native("vcan0").status == NativeVcanStatus.NO_KERNEL_CAN


def test_cli_status_prints_every_item(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    args = _parser().parse_args(["vcan", "status", "--cache", str(tmp_path)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    for key in (
        "kernel SocketCAN:",
        "native vcan0:",
        "qemu:",
        "VM tools:",
        "cache dir:",
        "VM image:",
    ):
        assert key in out
    assert "not built" in out


def test_native_run_is_killed_after_timeout(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        run_native(
            [sys.executable, "-c", "import time; time.sleep(30)"], cwd=None, env=None, timeout_s=0.5
        )
        == EXIT_TIMEOUT
    )
    assert "timeout" in capsys.readouterr().err
    assert (
        run_native([sys.executable, "-c", "raise SystemExit(3)"], cwd=None, env=None, timeout_s=30)
        == 3
    )


@pytest.mark.vcan  # so the vcan pass (inside the VM) runs it; the main pass may skip it
@pytest.mark.skipif(
    not native_vcan_available("vcan0"),
    reason="vcan0 not up here (runs inside the VM or on a vcan host)",
)
def test_native_path_where_vcan0_is_up() -> None:
    # Inside the VM (or on a host with vcan0 up) the helper must take the native path:
    # nothing to bring up, and run_with_vcan runs the command directly.
    assert bring_up_native("vcan0") == NativeVcanResult(
        status=NativeVcanStatus.UP, message="vcan0 is up (native vcan)"
    )
    rc = run_with_vcan(
        [sys.executable, "-c", "raise SystemExit(5)"], timeout_s=60, progress=lambda _m: None
    )
    assert rc == 5


# --- the real VM (-m vcanvm) --------------------------------------------------------------


@pytest.fixture
def vm_selected(request: pytest.FixtureRequest) -> None:
    """Boot VMs only when asked for with -m vcanvm, and never from inside the guest."""
    if "vcanvm" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("boots a QEMU VM (~15-30 s): select with -m vcanvm")
    if os.environ.get(GUEST_MARK_ENV) == "1":
        pytest.skip("already inside the vcan VM")


ROUNDTRIP = textwrap.dedent(
    """
    import os, sys, time, can
    assert os.environ["DDMR_T_TOKEN"] == "tok 1", os.environ.get("DDMR_T_TOKEN")
    tx = can.Bus(interface="socketcan", channel="vcan0")
    rx = can.Bus(interface="socketcan", channel="vcan0")
    n = 2000
    t0 = time.perf_counter()
    for i in range(n):
        tx.send(can.Message(arbitration_id=0x123, data=i.to_bytes(4, "little"), is_extended_id=False))
        m = rx.recv(timeout=2.0)
        assert m is not None and m.arbitration_id == 0x123 and bytes(m.data) == i.to_bytes(4, "little")
    dt = time.perf_counter() - t0
    print(f"socketcan vcan0: {n} send+recv round trips, {n / dt:.0f}/s")
    tx.shutdown(); rx.shutdown()
    open("written-in-guest.txt", "w").write("hello from the guest\\n")
    sys.exit(3)
    """
)


@pytest.mark.vcanvm
@pytest.mark.slow
def test_vm_runs_python_can_over_real_vcan0_and_propagates_exit_status(
    vm_selected: None, tmp_path: Path
) -> None:
    from hil.vcan import run_vm

    env = guest_environment(os.environ, {"DDMR_T_TOKEN": "tok 1"})
    out = io.BytesIO()
    res = run_vm([sys.executable, "-c", ROUNDTRIP], cwd=tmp_path, env=env, timeout_s=240, out=out)
    text = out.getvalue().decode()
    print(
        text, f"boot {res.boot_s:.1f} s, command {res.command_s:.1f} s, total {res.total_s:.1f} s"
    )
    assert res.failure is None, (res.failure, res.boot_log[-2000:])
    assert res.rc == 3, text
    assert "2000 send+recv round trips" in text
    assert "SeaBIOS" not in text and "Linux version" not in text  # no boot noise in the stream
    assert (tmp_path / "written-in-guest.txt").read_text() == "hello from the guest\n"


@pytest.mark.vcanvm
@pytest.mark.slow
def test_vm_hung_guest_is_killed_after_timeout(vm_selected: None) -> None:
    from hil.vcan import run_vm

    out = io.BytesIO()  # 30 s: boot takes 4-10 s on a loaded 2-core host
    res = run_vm(
        ["sh", "-c", "echo started; sleep 600"],
        cwd=ROOT,
        env=guest_environment(os.environ),
        timeout_s=30,
        out=out,
    )
    print(f"boot {res.boot_s} s, killed at {res.total_s:.1f} s")
    assert res.rc == EXIT_TIMEOUT and res.timed_out
    assert out.getvalue() == b"started\n"
    assert res.failure == "guest killed after the 30 s timeout while the command ran"
    assert res.total_s < 60  # the kill happened (QEMU would otherwise run for 600 s)
