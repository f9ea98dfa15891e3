"""The reference numerics the committed results are run in, so that a case comes out
the same on every machine, not only on the one that wrote it.

A closed-loop case is a chaotic system: a difference in the last bit of one solve can
turn a stall into a clearance some seconds later (case 97 at 87.5 % does: it stalls
with OpenBLAS's generic kernels and on an AVX-512 machine, and clears with the AVX2
ones).  Three libraries pick their arithmetic by the CPU they find: OpenBLAS its
kernels (dot products with or without FMA, of different widths), numpy its SIMD loops
(exp, log, power... of different accuracy), numba the target it compiles for.  Each
takes a setting from the environment, read once when the library loads, so the
reference is a set of environment variables, applied by ``apg experiment`` re-running
itself with them before it imports numpy (:mod:`apg.cli`).

The reference is x86-64-v3 (AVX2 and FMA, every x86 server CPU since 2013-2015):
OpenBLAS's Haswell kernels, numpy's dispatch capped below AVX-512, numba compiling for
Haswell.  On another architecture (aarch64), or an x86 CPU without AVX2 and FMA, there
is no reference and the variables are not set: results there are exact within the
machine only.  glibc's libm is not pinned: it takes its FMA variants on every CPU the
reference runs on.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Mapping

__all__ = ["REFERENCE", "in_effect", "is_reference", "reference_env"]

REFERENCE: Mapping[str, str] = {
    "OPENBLAS_CORETYPE": "Haswell",
    "OPENBLAS_NUM_THREADS": "1",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "NUMBA_CPU_NAME": "haswell",
}


def _applies() -> bool:
    """On x86-64 with AVX2 and FMA (forced onto a CPU without them, OpenBLAS's Haswell
    kernels would stop on an illegal instruction)."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as fh:
            flags = next((line.split(":", 1)[1].split() for line in fh
                          if line.startswith("flags")), [])  # fmt: skip
    except OSError:
        return False
    return {"avx2", "fma"} <= set(flags)


def reference_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """``env`` (default this process's environment) with the reference set on top."""
    out = dict(os.environ if env is None else env)
    if _applies():
        out.update(REFERENCE)
    return out


def is_reference(env: Mapping[str, str] | None = None) -> bool:
    """Whether ``env`` (default this process's) already holds the reference."""
    env = os.environ if env is None else env
    return not _applies() or all(env.get(k) == v for k, v in REFERENCE.items())


def in_effect() -> dict[str, str | None]:
    """What this process runs with, for a results document: each reference variable's
    value here (None: unset, the library's own choice by the CPU)."""
    return {k: os.environ.get(k) for k in REFERENCE}
