"""The parameter service's refusals as one battery (tests/hil): the same checks against every
controller that serves the host link (the Python node, the SocketCAN C node), through a real
hil.host_link.HostLink. Values as hil.param_service gives them."""

from __future__ import annotations

import pytest

from firmware_model.params import PARAM_COUNT, PARAM_IDS, params_crc
from hil.host_link import HostLink, HostLinkError
from protocol.codec import ParamOp, ParamStatus


def check_refusals(link: HostLink, active: list[int]) -> None:
    """Every refusal with its value, the active set unchanged after them; leaves a staged set
    the configuration check refuses (kv.lsh 3 with kv.rsh 5: code 3)."""
    pid = PARAM_IDS["kv.lsh"]
    with pytest.raises(HostLinkError, match=r"kv\.lsh = 8 refused: outside \[0, 7\]"):
        link.write(pid, 8)
    resp = link.request(ParamOp.WRITE, pid, 8)
    assert (resp.result, resp.value) == (ParamStatus.OUT_OF_RANGE, active[pid])  # the staged word, unchanged
    assert link.read(pid, staged=True) == active[pid]
    resp = link.request(ParamOp.READ, PARAM_COUNT)
    assert (resp.result, resp.value) == (ParamStatus.UNKNOWN_ID, 0)
    assert link.request(ParamOp.WRITE, 63, 1).result == ParamStatus.UNKNOWN_ID
    assert link.request(5).result == ParamStatus.BAD_OP  # type: ignore[arg-type]
    # each word in its own range, the pair not: check_config's code 3 (kv) refuses the set
    link.write(pid, 3)
    link.write(PARAM_IDS["kv.rsh"], 5)
    staged = link.read_all(staged=True)
    wrong = link.request(ParamOp.COMMIT, 0, params_crc(active))
    assert wrong.result == ParamStatus.CRC_MISMATCH and wrong.value & 0xFFFFFFFF == params_crc(staged)
    refused = link.request(ParamOp.COMMIT, 0, params_crc(staged))
    assert (refused.result, refused.value) == (ParamStatus.REFUSED, 3)
    assert link.read_all() == active
