"""Native one-liners Warp's kernel language lacks, each valid on CUDA and in the CPU backend's C++."""

import warp as wp


@wp.func_native("""
#if defined(__CUDA_ARCH__)
__threadfence();
#endif
""")
def thread_fence():
    """Order this thread's global writes before its later writes and atomics, device-wide (no-op on CPU,
    where the CPU backend runs one thread at a time)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __clz(x);
#else
return x == 0 ? 32 : __builtin_clz((unsigned int)x);
#endif
""")
def count_leading_zeros(x: int) -> int:
    """Leading zero bits of a 32-bit word; 32 for zero."""
    ...


@wp.func_native("""
union { float f; int i; } u; u.f = x; return u.i;
""")
def float_as_int(x: float) -> int:
    ...


@wp.func_native("""
union { float f; int i; } u; u.i = x; return u.f;
""")
def int_as_float(x: int) -> float:
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __fsub_rn(__fmul_rn(a, b), __fmul_rn(c, d));
#else
volatile float ab = a * b;
volatile float cd = c * d;
return ab - cd;
#endif
""")
def difference_of_products_rounded(a: float, b: float, c: float, d: float) -> float:
    """a*b - c*d with each product rounded on its own: never fused into an FMA, so swapping the two
    products negates the result exactly (what watertight edge functions of a shared edge rely on)."""
    ...
