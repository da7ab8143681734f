"""The CAN bus budget: round-robin service under a load ceiling (SPEC §7.2)."""

import pytest

from optiguide.powercube.protocol import BIT_RATES
from optiguide.powercube.scheduler import BusSchedule


@pytest.mark.parametrize("bit_rate", [500_000, 1_000_000])
def test_load_stays_under_the_ceiling_and_every_module_is_served(bit_rate):
    schedule = BusSchedule(num_modules=7, bit_rate=bit_rate)
    assert schedule.bus_load <= 0.70, f"computed load {schedule.bus_load:.2%}"
    served = [0] * 7
    for tick in range(100):
        for module in schedule.modules_in_tick(tick):
            served[module] += 1
        window = range(tick - schedule.ticks_per_round + 1, tick + 1)
        if window.start >= 0:
            seen = {m for t in window for m in schedule.modules_in_tick(t)}
            assert seen == set(range(7)), f"every module within {schedule.ticks_per_round} ticks"
    assert max(served) - min(served) <= 1, f"round robin serves evenly: {served}"
    assert schedule.ticks_per_round <= 10, "each module at least once per 10 ms"


def test_one_megabit_serves_two_modules_per_tick():
    schedule = BusSchedule(7, 1_000_000)
    assert schedule.pair_time == pytest.approx(250e-6)
    assert schedule.modules_per_tick == 2 and schedule.ticks_per_round == 4
    assert schedule.bus_load == pytest.approx(0.5)


def test_too_slow_a_bus_is_refused_with_the_reason():
    # 125 kbit/s: one pair takes 2 ms, more than the whole 1 ms tick.
    with pytest.raises(ValueError, match="not even one request/reply pair"):
        BusSchedule(7, 125_000)
    assert 125_000 in BIT_RATES
    with pytest.raises(ValueError, match="ceiling"):
        BusSchedule(7, 1_000_000, load_ceiling=1.5)
