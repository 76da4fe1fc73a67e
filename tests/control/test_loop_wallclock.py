"""RealTimeLoop additions for the device processes: period statistics, catch-up mode, stop reasons."""

from __future__ import annotations

import time

from exoctrl.control.loop import RealTimeLoop


def test_period_statistics_are_reported():
    stats = RealTimeLoop(0.002).run(lambda t: None, n_ticks=50)
    assert stats.ticks == 50
    assert stats.period_median_us > 0 and stats.period_max_us >= stats.period_p99_us >= stats.period_median_us


def test_catch_up_runs_every_tick_after_a_stall_skip_mode_drops_them():
    def stall(loop):
        def tick(t):
            if loop.stats.ticks == 0 and t < 0.002:
                time.sleep(0.02)  # one tick 10 periods long

        return tick

    skip = RealTimeLoop(0.002)
    s1 = skip.run(stall(skip), duration=0.06)
    catch = RealTimeLoop(0.002, catch_up=True)
    s2 = catch.run(stall(catch), duration=0.06)
    assert s1.skipped >= 5 and s2.skipped == 0
    assert s1.ticks == s2.ticks == 30  # the same number of ticks; catch-up ran the missed ones back to back


def test_stop_reason_from_inside_a_tick():
    loop = RealTimeLoop(0.001)
    stats = loop.run(lambda t: loop.stop("stale-feedback") if t > 0.005 else None, duration=1.0)
    assert stats.stopped_by == "stale-feedback" and stats.ticks < 1000
