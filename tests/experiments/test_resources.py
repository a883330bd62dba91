"""ResourceSampler: CPU and peak memory of the process while a block runs (the scaling suite and its benchmark)."""

import time

from pitfleet.experiments.resources import ResourceSampler


def test_the_sampler_sees_a_busy_block_and_a_larger_allocation():
    with ResourceSampler(interval_s=0.01) as sampler:
        start = time.perf_counter()
        while time.perf_counter() - start < 0.15:
            pass
        before = sampler.peak_rss
        block = bytearray(64 * 2**20)  # touched: 64 MiB resident
        time.sleep(0.05)
    assert sampler.samples and max(sampler.samples) > 10.0
    assert sampler.peak_rss >= before + 32 * 2**20
    n = len(sampler.samples)
    time.sleep(0.05)
    assert len(sampler.samples) == n  # stopped with the block
    del block
