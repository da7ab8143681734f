"""Which modules the CAN interface serves in each 1 ms tick (SPEC §7.2, bus budget).

One FRAMP_EXT request (6 data bytes) and its reply (8 bytes) per module served. At
1 Mbit/s with worst-case bit stuffing a pair takes 250 us, so seven modules need 1.75 ms:
they do not fit into one 1 ms tick. **Decision (SPEC):** the interface ticks at 1 ms and
serves, round robin, as many modules per tick as keep the computed bus load under the
ceiling (default 70 %); with set-points changing every 10 ms each module is then served
at least once per 10 ms at the usual bit rates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from optiguide.powercube.protocol import frame_time

REQUEST_BYTES = 6  # SET_MOVE FRAMP_EXT: command, motion, float32 target
REPLY_BYTES = 8  # the acknowledge: command, motion, float32 position, state, DIO


@dataclass(frozen=True)
class BusSchedule:
    """Round-robin service of ``num_modules`` modules at ``tick`` under a load ceiling."""

    num_modules: int
    bit_rate: int
    tick: float = 0.001
    load_ceiling: float = 0.70

    def __post_init__(self):
        if self.num_modules < 1:
            raise ValueError(f"need at least one module, got {self.num_modules}")
        if not 0.0 < self.load_ceiling <= 1.0:
            raise ValueError(f"load ceiling must lie in (0, 1], got {self.load_ceiling}")
        if not self.tick > 0.0:
            raise ValueError(f"tick must be positive, got {self.tick}")
        if self.modules_per_tick < 1:
            raise ValueError(
                f"not even one request/reply pair ({self.pair_time * 1e6:.0f} us) fits into "
                f"{self.load_ceiling:.0%} of a {self.tick * 1e3:g} ms tick at {self.bit_rate} bit/s"
            )

    @property
    def pair_time(self) -> float:
        """Bus time of one request and its reply [s] (worst-case stuffing)."""
        return frame_time(REQUEST_BYTES, self.bit_rate) + frame_time(REPLY_BYTES, self.bit_rate)

    @property
    def modules_per_tick(self) -> int:
        budget = self.load_ceiling * self.tick
        return min(self.num_modules, int(math.floor(budget / self.pair_time + 1e-12)))

    @property
    def ticks_per_round(self) -> int:
        """Ticks until every module has been served once."""
        return math.ceil(self.num_modules / self.modules_per_tick)

    @property
    def bus_load(self) -> float:
        """Computed bus load: the busiest tick's frames over the tick."""
        return self.modules_per_tick * self.pair_time / self.tick

    def modules_in_tick(self, tick_index: int) -> list[int]:
        """0-based indices of the modules served in tick ``tick_index`` (round robin)."""
        per_tick = self.modules_per_tick
        start = (tick_index * per_tick) % self.num_modules
        return [(start + k) % self.num_modules for k in range(per_tick)]
