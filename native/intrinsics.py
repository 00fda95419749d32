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


@wp.func_native("""
int* p = wp::address(counter, index);
#if defined(__CUDA_ARCH__)
unsigned int lane;
asm("mov.u32 %0, %%laneid;" : "=r"(lane));
unsigned int peers = __match_any_sync(__activemask(), (unsigned long long)p);
unsigned int leader = __ffs(peers) - 1;
int base = 0;
if (lane == leader)
    base = atomicAdd(p, __popc(peers));
base = __shfl_sync(peers, base, leader);
return base + __popc(peers & ((1u << lane) - 1u));
#else
int old = *p;
*p = old + 1;
return old;
#endif
""")
def aggregated_increment(counter: wp.array(dtype=int), index: int) -> int:
    """``atomic_add(counter, index, 1)``: the old value, each caller a distinct one. The threads of a warp
    that increment the same counter do it with one atomic (their leader's), and each takes its rank among
    them: queues and cursors that a whole level appends to stop serialising on one address."""
    ...
