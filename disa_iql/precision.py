"""bf16 matrix products on CPUs without bf16 units, computed by the fp32 kernels.

A native bf16 GEMM (AMX tiles, AVX512-BF16, tensor cores) multiplies bf16 operands, whose
products are exact in fp32 (8 + 8 significand bits), accumulates them in fp32 and rounds the
result to bf16 once. Where the CPU has no such instructions, PyTorch's bf16 GEMM is a slow
fallback (about 12x slower than fp32 here, BENCHMARKS.md). :class:`EmulatedBF16Gemms`
computes the same arithmetic with the fp32 kernels instead: it widens the bf16 operands to
fp32 (exact), runs the fp32 GEMM and rounds the result to bf16. Only the summation order can
differ from a native kernel, as between any two BLAS libraries, so a result can differ by one
bf16 rounding step (tests/test_precision.py). Forward and backward GEMMs are both covered:
the mode intercepts at the ATen level, where autograd's backward products also run.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from disa_iql.runinfo import native_cpu_bf16

_ATEN = torch.ops.aten
#: the ATen GEMMs that autocast, nn.Linear and the fused functional MLPs reach on CPU
GEMMS = frozenset({_ATEN.mm.default, _ATEN.addmm.default, _ATEN.bmm.default, _ATEN.baddbmm.default})


class EmulatedBF16Gemms(TorchDispatchMode):
    """Within this mode, every GEMM with a bf16 operand (:data:`GEMMS`) runs on fp32 copies
    of its operands and returns its result rounded to bf16; every other op is untouched.
    ``count`` is the number of GEMMs emulated so far (for tests and benchmarks)."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in GEMMS and any(
            isinstance(a, torch.Tensor) and a.dtype == torch.bfloat16 for a in args
        ):
            self.count += 1
            wide = [a.float() if isinstance(a, torch.Tensor) else a for a in args]
            return func(*wide, **kwargs).to(torch.bfloat16)
        return func(*args, **kwargs)


def emulates_bf16(device: torch.device | str) -> bool:
    """Whether bf16 GEMMs on ``device`` go through :class:`EmulatedBF16Gemms`: on a CPU
    without bf16 instructions (:func:`~disa_iql.runinfo.native_cpu_bf16`)."""
    return torch.device(device).type == "cpu" and not native_cpu_bf16()


@contextlib.contextmanager
def bf16_gemms(active: bool) -> Iterator[EmulatedBF16Gemms | None]:
    """:class:`EmulatedBF16Gemms` when ``active``, else nothing (no dispatch overhead)."""
    if not active:
        yield None
        return
    with EmulatedBF16Gemms() as mode:
        yield mode
