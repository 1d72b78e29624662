"""The controller's parameter set (C: firmware/src/fm_params.c, every name and number the same).

Runtime code, integer only: what the board does when a host reads, stages and commits
parameters. The set is the configuration's PARAM_COUNT words (a scale is mant, lsh,
rsh; bools 0/1; a uint32 as its int32 bit pattern). A write stages one word after
checking it against that word's bounds; a commit takes the whole staged set at once, only
while the drive is disabled, only when the committer's CRC-32 of the staged words is the
board's, and only when check_config accepts the set; the caller then binds the returned
configuration at a tick boundary. The active set's CRC-32 is its signature.
"""

from __future__ import annotations

from enum import IntEnum

from firmware_model.config_check import check_config
from firmware_model.fixed_config import FixedConfig, Scale
from firmware_model.qmath import s32_from_u32

PARAM_COUNT = 50
_MAX = (1 << 31) - 1
_MIN = -(1 << 31)
_MANT = 1 << 30
_VEL_HI = 10 << 24

# (word, name, lo, hi): a word outside [lo, hi] is never staged (the one-word ranges of
# check_config; the cross-field ones wait for the commit). C: param_lo / param_hi.
_SCALE = ((".mant", _MANT, _MAX), (".lsh", 0, 7), (".rsh", 0, 62))
_DINV = ((".mant", _MANT, _MAX), (".lsh", 0, 0), (".rsh", 1, 62))
_FIELDS: tuple[tuple[str, tuple[tuple[str, int, int], ...]], ...] = (
    ("inner_per_outer", (("", 1, 65535),)),
    ("outer_hz", (("", 1, _MAX),)),
    ("kv", _SCALE), ("kw", _SCALE), ("kds", _SCALE), ("kdth", _SCALE),
    ("d_q30", (("", 0, 1 << 30),)),
    ("alpha_bam", (("", _MIN, _MAX),)),
    ("k1_q21", (("", 0, _MAX),)), ("k2_q21", (("", 0, _MAX),)), ("k3_q21", (("", 0, _MAX),)),
    ("t_q31", (("", 1, 1 << 30),)),
    ("beta1_q16", (("", 0, _MAX),)), ("beta2t_q21", (("", 0, _MAX),)),
    ("b0v_q24", (("", 1, _MAX),)), ("b0w_q24", (("", 1, _MAX),)),
    ("eso_delta_q24", (("", 1, _VEL_HI),)),
    ("eso_dinv", _DINV),
    ("h1_q21", (("", 0, _MAX),)), ("h2_q21", (("", 0, _MAX),)), ("h3_q20", (("", 0, _MAX),)),
    ("smc_delta_q24", (("", 1, _VEL_HI),)),
    ("smc_dinv", _DINV),
    ("ilim_q27", (("", 0, _MAX),)),
    ("inv_b0v_q24", (("", 1, _MAX),)), ("inv_b0w_q24", (("", 1, _MAX),)),
    ("supply_q21", (("", 0, 511 << 21),)),
    ("est_pll", (("", 0, 1),)),
    ("pll_a_q30", (("", 0, 1 << 30),)), ("pll_b_q30", (("", 0, 1 << 30),)),
    ("kv_est", _SCALE), ("kw_est", _SCALE),
    ("bl_q24", (("", 0, _VEL_HI),)),
    ("h3bl_q21", (("", 0, _MAX),)),
)
PARAMS: tuple[tuple[int, str, int, int], ...] = tuple(
    (i, name, lo, hi)
    for i, (name, lo, hi) in enumerate((f + s, lo, hi) for f, subs in _FIELDS for s, lo, hi in subs)
)
PARAM_IDS: dict[str, int] = {name: i for i, name, _, _ in PARAMS}


class ParamResult(IntEnum):
    """C: fm_param_result_t."""

    OK = 0
    UNKNOWN_ID = 1  # id >= PARAM_COUNT
    OUT_OF_RANGE = 2  # the word is outside its bounds: not staged
    NOT_DISABLED = 3  # commit while the drive runs: nothing changes
    CRC_MISMATCH = 4  # commit with another CRC than the staged set's: nothing changes
    REFUSED = 5  # check_config refused the staged set (its code beside the result)


def config_to_words(c: FixedConfig) -> list[int]:
    """C: fm_config_to_words."""
    w: list[int] = []
    for name, _ in _FIELDS:
        v = getattr(c, name)
        if isinstance(v, Scale):
            w += (v.mant, v.lsh, v.rsh)
        else:
            w.append(s32_from_u32(int(v)))
    return w


def config_from_words(w: list[int] | tuple[int, ...]) -> FixedConfig:
    """C: fm_config_from_words (lsh and rsh as their low byte, est_pll as w != 0, uint32
    fields as the word's bit pattern)."""
    vals: dict[str, object] = {}
    i = 0
    for name, subs in _FIELDS:
        if len(subs) == 3:
            vals[name] = Scale(mant=w[i], lsh=w[i + 1] & 0xFF, rsh=w[i + 2] & 0xFF)
            i += 3
            continue
        v = w[i]
        i += 1
        vals[name] = v != 0 if name == "est_pll" else v & 0xFFFFFFFF if name in ("inner_per_outer", "alpha_bam") else v
    return FixedConfig(**vals)  # type: ignore[arg-type]


def params_crc(words: list[int] | tuple[int, ...]) -> int:
    """C: fm_params_crc: CRC-32 (zlib's) of the words, each 4 bytes little-endian."""
    crc = 0xFFFFFFFF
    for word in words:
        u = word & 0xFFFFFFFF
        for b in range(32):
            crc = (crc >> 1) ^ 0xEDB88320 if (crc ^ (u >> b)) & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


class ParamStore:
    """C: fm_params_t: the staged and the active words and the active set's CRC."""

    __slots__ = ("active", "active_crc", "staged")

    def __init__(self, cfg: FixedConfig) -> None:
        self.active = config_to_words(cfg)
        self.staged = list(self.active)
        self.active_crc = params_crc(self.active)

    def read(self, pid: int, *, staged: bool) -> tuple[ParamResult, int]:
        if not 0 <= pid < PARAM_COUNT:
            return ParamResult.UNKNOWN_ID, 0
        return ParamResult.OK, (self.staged if staged else self.active)[pid]

    def write(self, pid: int, value: int) -> ParamResult:
        if not 0 <= pid < PARAM_COUNT:
            return ParamResult.UNKNOWN_ID
        _, _, lo, hi = PARAMS[pid]
        if not lo <= value <= hi:
            return ParamResult.OUT_OF_RANGE
        self.staged[pid] = value
        return ParamResult.OK

    def discard(self) -> None:
        self.staged = list(self.active)

    def commit(self, set_crc: int, *, disabled: bool) -> tuple[ParamResult, int, FixedConfig | None]:
        """(result, check_config code, the new configuration on OK)."""
        if not disabled:
            return ParamResult.NOT_DISABLED, 0, None
        crc = params_crc(self.staged)
        if crc != set_crc:
            return ParamResult.CRC_MISMATCH, 0, None
        cfg = config_from_words(self.staged)
        code = check_config(cfg)
        if code:
            return ParamResult.REFUSED, code, None
        self.active = list(self.staged)
        self.active_crc = crc
        return ParamResult.OK, 0, cfg
