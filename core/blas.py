"""One OpenBLAS kernel family on every x86-64 CPU, chosen before numpy loads OpenBLAS.

OpenBLAS picks its kernels by CPU, and its AVX-512 ones round the last bits of a product
differently from its AVX2 ones. The simulated arm's IK along a line near a joint limit is that
sensitive: two recorded lines the tests check ran on AVX2 kernels and failed on an AVX-512 CPU.
Pinned to Haswell's (AVX2) kernels, the simulator and the benchmarks give one answer across
CPUs. Import this before numpy (the CLI and the tests do); a value already set is kept."""

from __future__ import annotations

import os
import platform
from pathlib import Path

KERNELS = "Haswell"


def pin_openblas_kernels() -> None:
    if "OPENBLAS_CORETYPE" in os.environ or platform.machine() not in ("x86_64", "AMD64"):
        return
    try:  # a CPU without AVX2 would stop on the first Haswell kernel: leave it OpenBLAS's choice
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return
    if " avx2" in flags and " fma" in flags:
        os.environ["OPENBLAS_CORETYPE"] = KERNELS
