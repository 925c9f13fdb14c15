"""ADC quantisation: a bipolar N-bit converter over +-full scale, with rail detection.

code = clamp(floor(x / lsb + 0.5) + 2^(N-1), 0, 2^N - 1), lsb = 2 FS / 2^N, and the value the
firmware sees is (code - 2^(N-1)) lsb: zero is a code, the top code is FS - lsb. A code at either
rail means the input was at or beyond the range (the firmware treats it as a sensor fault).
"""

from __future__ import annotations

import math


class Adc:
    """A bipolar ADC channel: ``read(x) -> (value, at_rail)``."""

    __slots__ = ("bits", "full_scale", "lsb", "mid", "top")

    def __init__(self, bits: int, full_scale: float):
        self.bits = bits
        self.full_scale = full_scale
        self.lsb = 2.0 * full_scale / (1 << bits)
        self.mid = 1 << (bits - 1)
        self.top = (1 << bits) - 1

    def code(self, x: float) -> int:
        """The converter's output code for input ``x`` (same unit as the full scale)."""
        if x != x:  # NaN reads as the bottom rail, as an open input would
            return 0
        c = math.floor(x / self.lsb + 0.5) + self.mid
        return 0 if c < 0 else (self.top if c > self.top else c)

    def read(self, x: float) -> tuple[float, bool]:
        """Quantised value and whether the code sits at a rail."""
        c = self.code(x)
        return (c - self.mid) * self.lsb, (c == 0 or c == self.top)
