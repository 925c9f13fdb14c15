"""What memory that is new to a process costs to touch on this machine.

A process under ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (the real-time nodes) has every page of a
new mapping faulted in and locked when it is made; without it, each page is faulted in when it
is first touched. Either way the first touch of fresh memory is a page fault, and on a virtual
machine whose host takes freed guest pages back (free page reporting) the host may have to find
the page too. This maps 1 MiB anonymous 200 times and touches every 4 KiB page of each, with and
without ``mlockall`` (``--lock``), and prints the time per MiB (p50, p99, max) and per page.

    python docs/experiments/fresh_pages.py [--lock] [--rounds 200]
"""

from __future__ import annotations

import argparse
import ctypes
import mmap
import time

import numpy as np

MIB = 1 << 20
PAGE = 4096


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lock", action="store_true", help="mlockall(MCL_CURRENT | MCL_FUTURE)")
    ap.add_argument("--rounds", type=int, default=200)
    a = ap.parse_args()
    if a.lock:
        rc = ctypes.CDLL(None, use_errno=True).mlockall(3)
        print("mlockall:", "granted" if rc == 0 else f"refused (errno {ctypes.get_errno()})")
    keep, us = [], []
    for _ in range(a.rounds):
        t0 = time.perf_counter_ns()
        m = mmap.mmap(-1, MIB)
        for off in range(0, MIB, PAGE):
            m[off] = 1
        us.append((time.perf_counter_ns() - t0) / 1e3)
        keep.append(m)  # never unmapped: every round is fresh memory
    x = np.asarray(us)
    p50, p99 = np.percentile(x, [50, 99])
    print(
        f"1 MiB of fresh memory ({MIB // PAGE} pages): p50 {p50:.0f} us, p99 {p99:.0f} us, max "
        f"{x.max():.0f} us; {p50 / (MIB // PAGE):.2f} us a page at the median"
    )


if __name__ == "__main__":
    main()
