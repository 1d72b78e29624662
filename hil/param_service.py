"""The controller's parameter service on the host link (C: fm_can_node.c, the same rules).

One ParamRequest in, one ParamResponse out, at once, on the node's own thread (the frames
come through its receive loop). The store is firmware_model.params.ParamStore, the board's
own: a WRITE stages one word after its bounds check, a COMMIT takes the whole staged set
only while the drive is not running, only with the staged set's CRC-32, only when the
configuration check accepts it; the node then binds it (`on_commit`) before the drive's
tick 0. A controller without a parameter set (the float ones) answers NO_PARAMS to
everything. What the response's value carries, per op (docs/PROTOCOL.md "Host link"):
READ / READ_STAGED / WRITE the word (WRITE: the staged word after the op), COMMIT OK and
DISCARD the active set's signature, CRC_MISMATCH the staged set's CRC, REFUSED the check's
code; every other outcome 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from firmware_model.fixed_config import FixedConfig
from firmware_model.params import PARAM_COUNT, ParamResult, ParamStore, params_crc
from firmware_model.qmath import s32_from_u32
from protocol.codec import ParamOp, ParamRequest, ParamStatus


@dataclass(kw_only=True)
class ParamStats:
    requests: int = 0
    refused: int = 0  # answered with another result than OK
    writes: int = 0  # words staged
    commits: int = 0  # sets taken (bound)
    signature: int = 0  # the active set's CRC-32 (0: no parameter set)
    cfg_err: int = 0  # the last refused commit's config check code

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class ParamService:
    """The board's side: `handle(req, disabled=...)` -> (result, value) for the response."""

    __slots__ = ("on_commit", "stats", "store")

    def __init__(self, cfg: FixedConfig | None, on_commit: Callable[[FixedConfig], None] | None = None) -> None:
        self.store = ParamStore(cfg) if cfg is not None else None
        self.on_commit = on_commit
        self.stats = ParamStats(signature=self.store.active_crc if self.store is not None else 0)

    def reset(self, cfg: FixedConfig | None) -> None:
        """The board's boot: the factory set active and staged."""
        self.store = ParamStore(cfg) if cfg is not None else None
        self.stats = ParamStats(signature=self.store.active_crc if self.store is not None else 0)

    def handle(self, req: ParamRequest, *, disabled: bool) -> tuple[int, int]:
        s = self.stats
        s.requests += 1
        status, value = self._op(req, disabled=disabled)
        if status != ParamStatus.OK:
            s.refused += 1
        return int(status), s32_from_u32(value)

    def _op(self, req: ParamRequest, *, disabled: bool) -> tuple[int, int]:
        st = self.store
        if st is None:
            return ParamStatus.NO_PARAMS, 0
        op, pid = req.op, req.param_id
        if op in (ParamOp.READ, ParamOp.READ_STAGED):
            return st.read(pid, staged=op == ParamOp.READ_STAGED)
        if op == ParamOp.WRITE:
            r = st.write(pid, req.value)
            if r == ParamResult.OK:
                self.stats.writes += 1
            return r, st.staged[pid] if 0 <= pid < PARAM_COUNT else 0
        if op == ParamOp.COMMIT:
            r, code, cfg = st.commit(req.value & 0xFFFFFFFF, disabled=disabled)
            if r == ParamResult.CRC_MISMATCH:
                return r, params_crc(st.staged)
            if r == ParamResult.REFUSED:
                self.stats.cfg_err = code
                return r, code
            if r != ParamResult.OK:
                return r, 0
            assert cfg is not None
            self.stats.commits += 1
            self.stats.signature = st.active_crc
            self.stats.cfg_err = 0
            if self.on_commit is not None:
                self.on_commit(cfg)
            return r, st.active_crc
        if op == ParamOp.DISCARD:
            st.discard()
            return ParamStatus.OK, st.active_crc
        return ParamStatus.BAD_OP, 0
