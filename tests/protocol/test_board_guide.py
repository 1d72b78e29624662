"""docs/BOARD.md, the motor-board guide, is held to the product: every message of the DBC,
every public function of the drive kit, every DriveRequest and ClearRefusal, the retry limit
of protocol.params, the files the export writes, the register bits it names, the board
link's variables and every link into the other documents (GitHub heading anchors)."""

from __future__ import annotations

import re
from pathlib import Path

import cantools
import pytest

from cli.main import main
from protocol.codec import ClearRefusal, DriveRequest
from protocol.params import AUTO_CLEAR_MAX, AUTO_CLEAR_WINDOW_S, ProtocolParams

ROOT = Path(__file__).resolve().parents[2]
GUIDE = ROOT / "docs" / "BOARD.md"
KIT_H = ROOT / "firmware" / "include" / "ddmr_drive.h"
DB = cantools.database.load_file(str(ROOT / "protocol/ddmr.dbc"), strict=True)


def _text() -> str:
    return GUIDE.read_text(encoding="utf-8")


def _section(title: str) -> str:
    m = re.search(rf"^## \d+\. {re.escape(title)}\n(.*?)(?=^## |\Z)", _text(), flags=re.M | re.S)
    assert m, f"docs/BOARD.md has no section `{title}`"
    return m.group(1)


def _public_kit_functions() -> list[str]:
    """The functions ddmr_drive.h declares (a declaration starts a line with its return type)."""
    names = re.findall(r"^[a-z][\w ]*?\**\b(ddmr_drive_\w+)\(", KIT_H.read_text(), flags=re.M)
    assert len(names) >= 10, names
    return names


def test_every_dbc_message_is_in_the_guide() -> None:
    text = _text()
    assert [m.name for m in DB.messages if f"`{m.name}`" not in text] == []


def test_every_public_kit_function_is_in_the_guide() -> None:
    text = _text()
    assert [f for f in _public_kit_functions() if not re.search(rf"`{f}\b", text)] == []


def test_every_request_and_refusal_is_named_with_its_value() -> None:
    faults = _section("State machine and fault classes")
    for enum in (DriveRequest, ClearRefusal):
        missing = [f"{e.name} ({e.value})" for e in enum if not re.search(rf"\b{e.name}\s+\({e.value}\b", faults)]
        assert missing == [], f"{enum.__name__} not named with its value: {missing}"


def test_the_retry_limit_is_protocol_params() -> None:
    faults = _section("State machine and fault classes")
    m = re.search(r"at most (\d+) times in any ([\d.]+) s \(`AUTO_CLEAR_MAX`, `AUTO_CLEAR_WINDOW_S`", faults)
    assert m, "the controller's retry limit and its names in protocol/params.py"
    assert (int(m.group(1)), float(m.group(2))) == (AUTO_CLEAR_MAX, AUTO_CLEAR_WINDOW_S)


def test_the_timing_table_is_the_protocols() -> None:
    p = ProtocolParams()
    rows = {}
    for line in _section("Timing").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3:
            rows[cells[0]] = cells[1]
    watchdog = next(v for k, v in rows.items() if k.startswith("command watchdog"))
    lost = next(v for k, v in rows.items() if k.startswith("controller lost"))
    status = rows["DriveStatus, DriveDiagnostics, DriveSession"]
    assert watchdog.startswith(f"{p.watchdog_timeout_ms} ms") and f"({p.watchdog_timeout_ms + 1} periods" in watchdog
    assert lost == f"{p.controller_lost_timeout_ms} ms"
    assert status.startswith(f"{1000 // p.status_hz} ms")
    every = int(re.search(r"#define DDMR_DRIVE_IDENTITY_EVERY (\d+)u", KIT_H.read_text()).group(1))  # type: ignore[union-attr]
    ident = rows["DriveIdentity, DriveConstants"]
    assert f"every {every}th periodic status" in ident and f"{p.status_hz // every} Hz" in ident


def test_the_bundle_table_lists_what_the_export_writes(tmp_path: Path) -> None:
    out = tmp_path / "bundle"
    assert main(["protocol", "export", "--out", str(out), "--bitrate", "500000"]) == 0
    table = _section("The board bundle")
    listed = set()
    for line in table.splitlines():
        if line.startswith("| `"):
            listed |= set(re.findall(r"`([\w.]+)`", line.split("|")[1]))
    assert listed == {p.name for p in out.iterdir()}


def test_every_ddmr_macro_and_board_link_variable_exists(tmp_path: Path) -> None:
    """Each DDMR_ name is in the bundle's headers or the board link's host layer, and every
    variable the harness hands a --board-cmd process is in the guide."""
    out = tmp_path / "bundle"
    assert main(["protocol", "export", "--out", str(out), "--bitrate", "500000"]) == 0
    host = (ROOT / "firmware/port/conformance/board_host.c").read_text()
    haystack = "".join(p.read_text() for p in out.glob("*.h")) + host
    text = _text()
    names = set(re.findall(r"\b(DDMR_[A-Z0-9_]*[A-Z0-9])\b", text))
    assert len(names) >= 15
    assert sorted(n for n in names if not re.search(rf"\b{n}\b", haystack)) == []
    spawn = (ROOT / "conformance/boards.py").read_text()
    env = set(re.findall(r"\b(DDMR_[A-Z_]+)=", spawn))
    assert len(env) >= 7 and sorted(env - names) == []


def test_the_status_register_bits_are_the_example_ports() -> None:
    """FDCAN PSR/ECR as the guide places them = the example port's register header."""
    regs = (ROOT / "firmware/port/stm32g431/stm32g431_regs.h").read_text()
    status = _section("CAN bus status")
    for field, name in (("BO", "FDCAN_PSR_BO"), ("EP", "FDCAN_PSR_EP")):
        bit = re.search(rf"PSR\.{field} \(bit (\d+)\)", status)
        assert bit and f"#define {name} (1u << {bit.group(1)})" in regs, field
    rec = re.search(r"ECR\.REC \(bits (\d+):(\d+)\)", status)
    shift = int(re.search(r"FDCAN_ECR_REC_SHIFT (\d+)u", regs).group(1))  # type: ignore[union-attr]
    mask = int(re.search(r"FDCAN_ECR_REC_MASK (0x[0-9A-F]+)u", regs).group(1), 16)  # type: ignore[union-attr]
    assert rec and (int(rec.group(2)), int(rec.group(1))) == (shift, shift + mask.bit_length() - 1)
    assert "error-passive is not bus-off" in status.lower().replace("**", "")


def _anchor(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation but '-' and '_' dropped,
    spaces to '-'."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@pytest.mark.parametrize("doc", ["BOARD.md"])
def test_every_link_reaches_a_document_and_heading(doc: str) -> None:
    text = (ROOT / "docs" / doc).read_text(encoding="utf-8")
    links = re.findall(r"\]\(([A-Z_]+\.md)(?:#([\w-]+))?\)", text)
    assert len(links) >= 20
    bad = []
    for target, anchor in links:
        path = ROOT / "docs" / target
        if not path.exists():
            bad.append(target)
            continue
        if anchor:
            headings = re.findall(r"^#+ (.+)$", path.read_text(encoding="utf-8"), flags=re.M)
            if anchor not in {_anchor(h) for h in headings}:
                bad.append(f"{target}#{anchor}")
    assert bad == []


def test_the_kit_header_points_to_the_guide() -> None:
    head = KIT_H.read_text().split("*/", 1)[0]
    assert "docs/BOARD.md" in head
