"""ctypes binding of the C firmware's host library (build/firmware/host/libfm.so).

`CController` has the shape of firmware_model.controller.FmController (reset, outer_due,
set_reference, step, update_com_pose, the state words by the same names), running the C
code. `config_words` and `STATE_WORDS` fix the flat word orders that the C test harness
(firmware/port/replay) uses, so a trace runner's digest can be recomputed from the model.
Standard library only; build time / host side, never part of the firmware.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

from firmware_model.config import FixedConfig
from firmware_model.controller import FmController, Status
from firmware_model.params import PARAM_COUNT, config_to_words
from firmware_model.signals import N_SIGNALS

c_i32 = ctypes.c_int32
c_u32 = ctypes.c_uint32
c_i64 = ctypes.c_int64


class FmScaleT(ctypes.Structure):
    _fields_ = (("mant", c_i32), ("lsh", ctypes.c_uint8), ("rsh", ctypes.c_uint8))


_CONFIG_FIELDS: tuple[tuple[str, type], ...] = (
    ("inner_per_outer", c_u32),
    ("outer_hz", c_i32),
    ("kv", FmScaleT),
    ("kw", FmScaleT),
    ("kds", FmScaleT),
    ("kdth", FmScaleT),
    ("d_q30", c_i32),
    ("alpha_bam", c_u32),
    ("k1_q21", c_i32),
    ("k2_q21", c_i32),
    ("k3_q21", c_i32),
    ("t_q31", c_i32),
    ("beta1_q16", c_i32),
    ("beta2t_q21", c_i32),
    ("b0v_q24", c_i32),
    ("b0w_q24", c_i32),
    ("eso_delta_q24", c_i32),
    ("eso_dinv", FmScaleT),
    ("h1_q21", c_i32),
    ("h2_q21", c_i32),
    ("h3_q20", c_i32),
    ("smc_delta_q24", c_i32),
    ("smc_dinv", FmScaleT),
    ("ilim_q27", c_i32),
    ("inv_b0v_q24", c_i32),
    ("inv_b0w_q24", c_i32),
    ("supply_q21", c_i32),
    ("est_pll", ctypes.c_bool),
    ("pll_a_q30", c_i32),
    ("pll_b_q30", c_i32),
    ("kv_est", FmScaleT),
    ("kw_est", FmScaleT),
    ("bl_q24", c_i32),
    ("h3bl_q21", c_i32),
)


class FmConfigT(ctypes.Structure):
    _fields_ = _CONFIG_FIELDS


class FmDiagT(ctypes.Structure):
    _fields_ = (("counts", c_u32 * N_SIGNALS), ("tick_events", c_u32), ("total", c_u32))


class FmEsoT(ctypes.Structure):
    _fields_ = (("x1hat", c_i32), ("x2hat", c_i32), ("e1", c_i32), ("acc", c_i32), ("fal", c_i32))


class FmSmcT(ctypes.Structure):
    _fields_ = (
        ("integ", c_i32), ("eps", c_i32), ("fal", c_i32), ("s", c_i32), ("acc", c_i32), ("u", c_i64),
    )


_I32_STATE = (
    "turns", "dc_r", "dc_l", "ds", "v_meas", "w_meas", "x_com", "y_com", "x_r", "y_r", "v_r", "w_r",
    "dx_ref", "dy_ref", "e_x", "e_y", "e_th", "ex_t", "ey_t", "k2_vr", "k3_vr", "v_p", "w_p",
    "vdot_v", "vdot_w", "u_r", "u_l", "om_sum", "om_diff",
)
_U32_STATE = ("prev_r", "prev_l", "th_bam", "th_r_bam", "outer_count")
_BOOL_STATE = ("vp_valid", "saturated", "started", "eso_started")


class FmPllT(ctypes.Structure):
    _fields_ = (("q", c_i32), ("om", c_i32), ("ticks", ctypes.c_uint8))


class FmStateT(ctypes.Structure):
    _fields_ = (
        ("cfg", ctypes.POINTER(FmConfigT)),
        ("diag", FmDiagT),
        ("eso_v", FmEsoT),
        ("eso_w", FmEsoT),
        ("smc_v", FmSmcT),
        ("smc_w", FmSmcT),
        ("pll_r", FmPllT),
        ("pll_l", FmPllT),
        ("x_o", c_i64),
        ("y_o", c_i64),
        ("th_frac", c_i64),
        ("dth", c_i64),
        *((n, c_i32) for n in _I32_STATE),
        *((n, c_u32) for n in _U32_STATE),
        *((n, ctypes.c_bool) for n in _BOOL_STATE),
        ("cfg_err", ctypes.c_uint8),
    )


class FmParamsT(ctypes.Structure):
    _fields_ = (("staged", c_i32 * PARAM_COUNT), ("active", c_i32 * PARAM_COUNT), ("active_crc", c_u32))


class FmRefT(ctypes.Structure):
    _fields_ = (("x_r", c_i32), ("y_r", c_i32), ("th_r", c_u32), ("v_r", c_i32), ("w_r", c_i32))


class FmRefstreamCfgT(ctypes.Structure):
    _fields_ = (("inv16hz_q32", c_i32), ("th_step_q32", c_i64), ("dsa_q30", c_i32), ("dca_q30", c_i32),
                ("dv_q24", c_i32), ("dw_q24", c_i32))


class FmRefstreamT(ctypes.Structure):
    """fm_refstream_t (fm_refstream.h): the C twin of firmware_model.refstream.RefStream."""

    _fields_ = (
        ("cfg", FmRefstreamCfgT), ("slot_j", c_u32 * 32), ("slot_mask", ctypes.c_uint8 * 32),
        ("slot_val", (c_i32 * 5) * 32), ("mode", ctypes.c_uint8), ("extrapolated", ctypes.c_bool),
        ("x_r", c_i32), ("y_r", c_i32), ("th_r", c_u32), ("v_r", c_i32), ("w_r", c_i32), ("v_set", c_i32),
        ("w_set", c_i32), ("vel_age", c_u32), ("missing", c_u32), ("missing_run", c_u32), ("late", c_u32),
        ("bad_part", c_u32), ("stops", c_u32),
    )


_ESO = ("x1hat", "x2hat", "e1", "acc", "fal")
_SMC = ("integ", "eps", "fal", "s", "acc", "u")
_PLL = ("q", "om", "ticks")
# The flat state word order of firmware/port/replay/fm_replay.c (fm_state_words):
# (struct, slot) as in firmware_model.signals; struct "" is the controller itself.
STATE_WORDS: tuple[tuple[str, str], ...] = (
    *(("eso_v", s) for s in _ESO),
    *(("eso_w", s) for s in _ESO),
    *(("smc_v", s) for s in _SMC),
    *(("smc_w", s) for s in _SMC),
    *(("pll_r", s) for s in _PLL),
    *(("pll_l", s) for s in _PLL),
    *(("", s) for s in ("x_o", "y_o", "th_frac", "dth")),
    *(("", s) for s in _I32_STATE),
    *(("", s) for s in _U32_STATE),
    *(("", s) for s in _BOOL_STATE),
)
N_STATE_WORDS = len(STATE_WORDS) + N_SIGNALS + 1  # + diag counts + diag total


def config_words(cfg: FixedConfig) -> list[int]:
    """The configuration as the flat word list of fm_config_from_words (uint32 as int32)."""
    return config_to_words(cfg)


def config_struct(cfg: FixedConfig) -> FmConfigT:
    c = FmConfigT()
    for name, ctype in _CONFIG_FIELDS:
        v = getattr(cfg, name)
        if ctype is FmScaleT:
            setattr(c, name, FmScaleT(v.mant, v.lsh, v.rsh))
        else:
            setattr(c, name, v)
    return c


def config_check(lib: ctypes.CDLL, cfg: FixedConfig) -> int:
    """The C's own fm_config_check of cfg (0, or the code of the first bad field)."""
    c = config_struct(cfg)
    return int(lib.fm_config_check(ctypes.byref(c)))


def model_state_words(fm: FmController) -> list[int]:
    """Every state word of the model in STATE_WORDS order, then diag counts and total."""
    out = [int(getattr(getattr(fm, st) if st else fm, slot)) for st, slot in STATE_WORDS]
    out += fm.diag.counts
    out.append(fm.diag.total)
    return out


def words_digest(words: list[int]) -> int:
    """FNV-1a 64 with one step per word (the word's 64-bit two's complement pattern xored in,
    then multiplied by the FNV prime), as fm_words_digest."""
    h = 0xCBF29CE484222325
    for w in words:
        h = ((h ^ (w & 0xFFFFFFFFFFFFFFFF)) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def load_library(path: Path) -> ctypes.CDLL:
    """Load libfm.so and declare the signatures; checks the struct layouts against C."""
    lib = ctypes.CDLL(str(path))
    p_state = ctypes.POINTER(FmStateT)
    lib.fm_init.argtypes = (p_state, ctypes.POINTER(FmConfigT))
    lib.fm_init.restype = ctypes.c_int
    lib.fm_config_check.argtypes = (ctypes.POINTER(FmConfigT),)
    lib.fm_config_check.restype = ctypes.c_int
    p_params = ctypes.POINTER(FmParamsT)
    lib.fm_params_init.argtypes = (p_params, ctypes.POINTER(FmConfigT))
    lib.fm_params_init.restype = None
    lib.fm_params_read.argtypes = (p_params, c_u32, ctypes.c_bool, ctypes.POINTER(c_i32))
    lib.fm_params_read.restype = ctypes.c_int
    lib.fm_params_write.argtypes = (p_params, c_u32, c_i32)
    lib.fm_params_write.restype = ctypes.c_int
    lib.fm_params_discard.argtypes = (p_params,)
    lib.fm_params_discard.restype = None
    lib.fm_params_commit.argtypes = (p_params, c_u32, ctypes.c_bool, ctypes.POINTER(FmConfigT),
                                     ctypes.POINTER(ctypes.c_int))
    lib.fm_params_commit.restype = ctypes.c_int
    lib.fm_params_crc.argtypes = (ctypes.POINTER(c_i32), c_u32)
    lib.fm_params_crc.restype = c_u32
    lib.fm_param_bounds.argtypes = (c_u32, ctypes.POINTER(c_i32), ctypes.POINTER(c_i32))
    lib.fm_param_bounds.restype = ctypes.c_bool
    lib.fm_reset.argtypes = (p_state, c_i32, c_i32, c_i64, c_i32, c_u32, c_u32)
    lib.fm_reset.restype = None
    lib.fm_set_reference.argtypes = (p_state, c_i32, c_i32, c_u32, c_i32, c_i32)
    lib.fm_set_reference.restype = None
    lib.fm_update_com_pose.argtypes = (p_state,)
    lib.fm_update_com_pose.restype = None
    lib.fm_step.argtypes = (p_state, c_u32, c_u32)
    lib.fm_step.restype = ctypes.c_int
    lib.fm_tick.argtypes = (p_state, c_u32, c_u32, ctypes.POINTER(FmRefT))
    lib.fm_tick.restype = ctypes.c_int
    lib.fm_state_words.argtypes = (p_state, ctypes.POINTER(c_i64))
    lib.fm_state_words.restype = None
    p_rs = ctypes.POINTER(FmRefstreamT)
    p_rscfg = ctypes.POINTER(FmRefstreamCfgT)
    lib.fm_refstream_config.argtypes = (ctypes.POINTER(FmConfigT), p_rscfg)
    lib.fm_refstream_config.restype = ctypes.c_int
    lib.fm_ref_reset.argtypes = (p_rs, p_rscfg, c_i32, c_i32, c_u32)
    lib.fm_ref_reset.restype = None
    lib.fm_ref_part.argtypes = (p_rs, c_u32, c_u32, c_i32, c_u32)
    lib.fm_ref_part.restype = ctypes.c_bool
    lib.fm_ref_velocity.argtypes = (p_rs, ctypes.c_int16, ctypes.c_int16)
    lib.fm_ref_velocity.restype = None
    lib.fm_ref_has_sample.argtypes = (p_rs, c_u32)
    lib.fm_ref_has_sample.restype = ctypes.c_bool
    lib.fm_ref_next.argtypes = (p_rs, c_u32, ctypes.POINTER(FmRefT))
    lib.fm_ref_next.restype = None
    lib.fm_sizeof_refstream.restype = c_u32
    lib.fm_sizeof_state.restype = c_u32
    lib.fm_sizeof_config.restype = c_u32
    lib.isqrt_u64.argtypes = (ctypes.c_uint64,)
    lib.isqrt_u64.restype = c_u32
    lib.q29_root4_q24.argtypes = (c_u32,)
    lib.q29_root4_q24.restype = c_u32
    lib.q29_fal_q24.argtypes = (c_i32, c_i32, FmScaleT)
    lib.q29_fal_q24.restype = c_i32
    lib.q30_sin.argtypes = (c_u32,)
    lib.q30_sin.restype = c_i32
    lib.q30_cos.argtypes = (c_u32,)
    lib.q30_cos.restype = c_i32
    if lib.fm_sizeof_refstream() != ctypes.sizeof(FmRefstreamT):
        raise RuntimeError(f"{path}: fm_refstream_t is {lib.fm_sizeof_refstream()} bytes, firmware.cbind's "
                           f"{ctypes.sizeof(FmRefstreamT)}")
    if lib.fm_sizeof_state() != ctypes.sizeof(FmStateT) or lib.fm_sizeof_config() != ctypes.sizeof(FmConfigT):
        raise RuntimeError(
            f"{path}: struct layout differs from firmware.cbind (state {lib.fm_sizeof_state()} vs "
            f"{ctypes.sizeof(FmStateT)}, config {lib.fm_sizeof_config()} vs {ctypes.sizeof(FmConfigT)})"
        )
    return lib


class CController:
    """The C controller (fm_state_t) behind FmController's method names."""

    def __init__(self, lib: ctypes.CDLL, cfg: FixedConfig) -> None:
        self.lib = lib
        self.fixed_config = cfg
        self._cfg = config_struct(cfg)
        self.st = FmStateT()
        self._pst = ctypes.byref(self.st)
        self._words = (c_i64 * N_STATE_WORDS)()
        self.init_result = int(lib.fm_init(self._pst, ctypes.byref(self._cfg)))  # fm_cfg_err_t

    def reset(self, *, x0_q20: int, y0_q20: int, th0_frac48: int, th0_turns: int, enc_r0: int, enc_l0: int) -> None:
        self.lib.fm_reset(self._pst, x0_q20, y0_q20, th0_frac48, th0_turns, enc_r0 & 0xFFFFFFFF, enc_l0 & 0xFFFFFFFF)

    def outer_due(self) -> bool:
        return bool(self.st.outer_count == 0)

    def set_reference(self, x_r_q20: int, y_r_q20: int, th_r_bam: int, v_r_q24: int, w_r_q24: int) -> None:
        self.lib.fm_set_reference(self._pst, x_r_q20, y_r_q20, th_r_bam & 0xFFFFFFFF, v_r_q24, w_r_q24)

    def step(self, enc_r: int, enc_l: int) -> Status:
        return Status(self.lib.fm_step(self._pst, enc_r & 0xFFFFFFFF, enc_l & 0xFFFFFFFF))

    def update_com_pose(self) -> None:
        self.lib.fm_update_com_pose(self._pst)

    def state_words(self) -> list[int]:
        """Every state word in STATE_WORDS order (read by the C's own fm_state_words)."""
        self.lib.fm_state_words(self._pst, self._words)
        return list(self._words)

    def __getattr__(self, name: str) -> Any:
        """Any other state field by its model name (u_r, v_meas, eso_v.x2hat, turns, ...)."""
        return getattr(self.__dict__["st"], name)
