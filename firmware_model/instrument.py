"""Range instrumentation (MATLAB Fixed-Point Designer style min/max logging).

`InstrumentedFmController` is the firmware with a debug hook: after every step it reads
each signal of firmware_model.signals from its slot and updates a running min and max.
Saturations are counted by the normal build too (Diag.counts, on the saturating branch
only), so the plain FmController.step stays allocation-free and cheap; this subclass
costs ~one getattr and two compares per signal per step. Integer-only.
"""

from __future__ import annotations

from firmware_model.config import FixedConfig
from firmware_model.controller import FmController, Status
from firmware_model.signals import SIGNALS

WRAPPING_SIGNALS = frozenset({"e_th"})  # binary angles use the whole word by design
_EMPTY_MIN = 1 << 64  # above any int64: "no sample yet"
_EMPTY_MAX = -(1 << 64)


class InstrumentedFmController(FmController):
    """FmController that records min/max of every signal (C: built with FM_INSTRUMENT)."""

    __slots__ = ("_probes", "n_steps", "sig_max", "sig_min")

    def __init__(self, cfg: FixedConfig) -> None:
        n = len(SIGNALS)
        self.sig_min = [0] * n
        self.sig_max = [0] * n
        self.n_steps = 0
        self._probes: list[tuple[object, str, int]] = []
        super().__init__(cfg)
        for i, (_name, _unit, _w, _f, struct, slot) in enumerate(SIGNALS):
            obj: object = getattr(self, struct) if struct else self
            self._probes.append((obj, slot, i))

    def reset(self, *, x0_q20: int, y0_q20: int, th0_frac48: int, th0_turns: int, enc_r0: int, enc_l0: int) -> None:
        super().reset(
            x0_q20=x0_q20, y0_q20=y0_q20, th0_frac48=th0_frac48, th0_turns=th0_turns,
            enc_r0=enc_r0, enc_l0=enc_l0,
        )
        i = 0
        n = len(self.sig_min)
        while i < n:
            self.sig_min[i] = _EMPTY_MIN
            self.sig_max[i] = _EMPTY_MAX
            i += 1
        self.n_steps = 0

    def step(self, enc_r: int, enc_l: int) -> Status:
        st = FmController.step(self, enc_r, enc_l)
        lo = self.sig_min
        hi = self.sig_max
        for obj, slot, i in self._probes:
            v = int(getattr(obj, slot))
            if v < lo[i]:
                lo[i] = v
            if v > hi[i]:
                hi[i] = v
        self.n_steps += 1
        return st

    def headroom_bits(self, i: int) -> int:
        """Unused magnitude bits of signal i: (word - 1) - bit_length(max |value|); -1 for
        signals that wrap by design (binary angles)."""
        name, _unit, word, _frac, _s, _slot = SIGNALS[i]
        if name in WRAPPING_SIGNALS:
            return -1
        if self.n_steps == 0:
            return word - 1
        m = max(-self.sig_min[i], self.sig_max[i])
        return (word - 1) - m.bit_length()
