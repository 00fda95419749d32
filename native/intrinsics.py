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
#if defined(__CUDA_ARCH__)
return __ffs(x) - 1;
#else
return x == 0 ? -1 : __builtin_ctz((unsigned int)x);
#endif
""")
def lowest_set_bit(x: int) -> int:
    """Index of the lowest set bit of a 32-bit word; -1 for zero."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return (wp::int64)clock64();
#else
return 0;
#endif
""")
def device_clock() -> wp.int64:
    """The SM's cycle counter (0 on the CPU backend): for timing phases of a one-block kernel from inside."""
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


@wp.func_native("""
int* p = wp::address(counter, index);
#if defined(__CUDA_ARCH__)
unsigned int lane;
asm("mov.u32 %0, %%laneid;" : "=r"(lane));
unsigned int peers = __match_any_sync(__activemask(), (unsigned long long)p);
unsigned int leader = __ffs(peers) - 1;
int below = 0, total = 0;  // the amounts of the peers below this lane, and of all of them
for (unsigned int rest = peers; rest != 0u; rest &= rest - 1u) {
    unsigned int src = __ffs(rest) - 1;
    int v = __shfl_sync(peers, amount, src);
    total += v;
    if (src < lane)
        below += v;
}
int base = 0;
if (lane == leader)
    base = atomicAdd(p, total);
base = __shfl_sync(peers, base, leader);
return base + below;
#else
int old = *p;
*p = old + amount;
return old;
#endif
""")
def aggregated_reserve(counter: wp.array(dtype=int), index: int, amount: int) -> int:
    """``atomic_add(counter, index, amount)``: the first of ``amount`` consecutive slots, each caller its own
    (``aggregated_increment`` for any amount). The warp's callers of one counter take theirs with one atomic
    (their leader's), each offset by the amounts of the lanes below it."""
    ...


@wp.func_native("""
int* c = wp::address(count, index);
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 800
unsigned int lane;
asm("mov.u32 %0, %%laneid;" : "=r"(lane));
unsigned int peers = __match_any_sync(__activemask(), (unsigned long long)c);
unsigned int counted = __reduce_add_sync(peers, (unsigned int)amount);
unsigned int total = weighted ? __reduce_add_sync(peers, (unsigned int)value) : 0u;
if (lane == (unsigned int)(__ffs(peers) - 1)) {
    atomicAdd(c, (int)counted);  // results unused: fire-and-forget reductions (RED), no round trip
    if (weighted)
        atomicAdd(wp::address(weight, index), (int)total);
}
#elif defined(__CUDA_ARCH__)
atomicAdd(c, amount);
if (weighted)
    atomicAdd(wp::address(weight, index), value);
#else
*c += amount;
if (weighted)
    *wp::address(weight, index) += value;
#endif
""")
def aggregated_bin_add(count: wp.array(dtype=int), weight: wp.array(dtype=int), index: int, amount: int,
                       value: int, weighted: bool):
    """``count[index] += amount`` and, when ``weighted``, ``weight[index] += value``, returning nothing. The
    threads of a warp adding to the same bin do it with one reduction each (their leader's, the amounts
    summed by ``__reduce_add_sync``). ``aggregated_increment`` returns the old count, which makes every add a
    round trip to L2 that the thread waits for: three per reference and level while binning (session 8's
    SASS: ATOMG where this is REDG). ``weighted`` must be the same in every thread of the warp."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
atomicAdd(wp::address(count, index), amount);  // results unused: reductions (RED), no round trip
if (weighted)
    atomicAdd(wp::address(weight, index), value);
#else
*wp::address(count, index) += amount;
if (weighted)
    *wp::address(weight, index) += value;
#endif
""")
def direct_bin_add(count: wp.array(dtype=int), weight: wp.array(dtype=int), index: int, amount: int, value: int,
                   weighted: bool):
    """``aggregated_bin_add`` without the warp's peers found and summed first: one reduction per thread.
    Fewer instructions where a warp's threads add to different bins, more L2 atomics where they share one."""
    ...


@wp.func_native("""
wp::vec3* box_lo = wp::address(bin_lo, index);
wp::vec3* box_hi = wp::address(bin_hi, index);
#if defined(__CUDA_ARCH__)
for (int k = 0; k < 3; ++k) {
    // float min and max with integer atomics, as in aggregated_grow_box (-0 as +0 first)
    float fl = lo.c[k] == 0.0f ? 0.0f : lo.c[k];
    float fh = hi.c[k] == 0.0f ? 0.0f : hi.c[k];
    if (fl >= 0.0f) atomicMin((int*)&box_lo->c[k], __float_as_int(fl));
    else atomicMax((unsigned int*)&box_lo->c[k], __float_as_uint(fl));
    if (fh >= 0.0f) atomicMax((int*)&box_hi->c[k], __float_as_int(fh));
    else atomicMin((unsigned int*)&box_hi->c[k], __float_as_uint(fh));
}
#else
for (int k = 0; k < 3; ++k) {
    box_lo->c[k] = box_lo->c[k] < lo.c[k] ? box_lo->c[k] : lo.c[k];
    box_hi->c[k] = box_hi->c[k] > hi.c[k] ? box_hi->c[k] : hi.c[k];
}
#endif
""")
def direct_grow_box(bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3), index: int, lo: wp.vec3,
                    hi: wp.vec3):
    """``aggregated_grow_box`` without the warp's reduction over peers: six integer atomics per thread (boxes
    free of NaNs)."""
    ...


@wp.func_native("""
wp::vec3* box_lo = wp::address(bin_lo, index);
wp::vec3* box_hi = wp::address(bin_hi, index);
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 800
unsigned int lane;
asm("mov.u32 %0, %%laneid;" : "=r"(lane));
unsigned int peers = __match_any_sync(__activemask(), (unsigned long long)box_lo);
bool leader = lane == (unsigned int)(__ffs(peers) - 1);
for (int k = 0; k < 3; ++k) {
    // floats as order-preserving ints (negative ones with their magnitude bits flipped), reduced over the peers
    int l = __float_as_int(lo.c[k]);
    int h = __float_as_int(hi.c[k]);
    l = __reduce_min_sync(peers, l < 0 ? l ^ 0x7fffffff : l);
    h = __reduce_max_sync(peers, h < 0 ? h ^ 0x7fffffff : h);
    if (leader) {
        // float min and max with integer atomics: non-negative floats order as ints, negative ones reversed
        // as unsigned ints (no compare-and-swap loop, which contended bins retry over and over)
        // (-0 becomes +0 first: as an int it is INT_MIN, below every negative float)
        int bl = l < 0 ? l ^ 0x7fffffff : l;
        int bh = h < 0 ? h ^ 0x7fffffff : h;
        float fl = bl == (int)0x80000000 ? 0.0f : __int_as_float(bl);
        float fh = bh == (int)0x80000000 ? 0.0f : __int_as_float(bh);
        if (fl >= 0.0f) atomicMin((int*)&box_lo->c[k], __float_as_int(fl));
        else atomicMax((unsigned int*)&box_lo->c[k], __float_as_uint(fl));
        if (fh >= 0.0f) atomicMax((int*)&box_hi->c[k], __float_as_int(fh));
        else atomicMin((unsigned int*)&box_hi->c[k], __float_as_uint(fh));
    }
}
#elif defined(__CUDA_ARCH__)
for (int k = 0; k < 3; ++k) {
    wp::atomic_min(&box_lo->c[k], lo.c[k]);
    wp::atomic_max(&box_hi->c[k], hi.c[k]);
}
#else
for (int k = 0; k < 3; ++k) {
    box_lo->c[k] = box_lo->c[k] < lo.c[k] ? box_lo->c[k] : lo.c[k];
    box_hi->c[k] = box_hi->c[k] > hi.c[k] ? box_hi->c[k] : hi.c[k];
}
#endif
""")
def aggregated_grow_box(bin_lo: wp.array(dtype=wp.vec3), bin_hi: wp.array(dtype=wp.vec3), index: int, lo: wp.vec3,
                        hi: wp.vec3):
    """``atomic_min(bin_lo, index, lo)`` and ``atomic_max(bin_hi, index, hi)`` for boxes free of NaNs. The
    threads of a warp that grow the same box reduce their boxes first (one atomic per component for all of
    them), and the atomics are integer ones: a level's bins take every reference of their nodes."""
    ...


@wp.func_native("""
float* p = wp::address(a, index);
#if defined(__CUDA_ARCH__)
*reinterpret_cast<float4*>(p) = make_float4(v.c[0], v.c[1], v.c[2], v.c[3]);
#else
p[0] = v.c[0]; p[1] = v.c[1]; p[2] = v.c[2]; p[3] = v.c[3];
#endif
""")
def store_float4(a: wp.array(dtype=float), index: int, v: wp.vec4):
    """a[index : index + 4] = v with one 16-byte store (``index`` a multiple of 4 in a 16-byte aligned array)."""
    ...


@wp.func_native("""
float* p = wp::address(a, index);
#if defined(__CUDA_ARCH__)
*reinterpret_cast<float2*>(p) = make_float2(x, y);
#else
p[0] = x; p[1] = y;
#endif
""")
def store_float2(a: wp.array(dtype=float), index: int, x: float, y: float):
    """a[index], a[index + 1] = x, y with one 8-byte store (``index`` even)."""
    ...


@wp.func_native("""
const float* p = wp::address(a, index);
#if defined(__CUDA_ARCH__)
float4 v = __ldcg(reinterpret_cast<const float4*>(p));
return wp::vec4(v.x, v.y, v.z, v.w);
#else
return wp::vec4(p[0], p[1], p[2], p[3]);
#endif
""")
def load_float4_from_l2(a: wp.array(dtype=float), index: int) -> wp.vec4:
    """a[index : index + 4] in one 16-byte load that bypasses L1 (``ld.global.cg``): what another SM wrote
    and fenced, never a stale L1 line (an atomic add of zero per float did this before, six round trips)."""
    ...


@wp.func_native("""
const float* p = wp::address(a, index);
#if defined(__CUDA_ARCH__)
float2 v = __ldcg(reinterpret_cast<const float2*>(p));
return wp::vec2(v.x, v.y);
#else
return wp::vec2(p[0], p[1]);
#endif
""")
def load_float2_from_l2(a: wp.array(dtype=float), index: int) -> wp.vec2:
    """a[index], a[index + 1] in one 8-byte load that bypasses L1 (``index`` even)."""
    ...


@wp.func_native("""
const int* p = wp::address(a, index);
#if defined(__CUDA_ARCH__)
return __ldcg(p);
#else
return *p;
#endif
""")
def load_int_from_l2(a: wp.array(dtype=int), index: int) -> int:
    """a[index] through L2 (``ld.global.cg``): an int another SM wrote and fenced, never a stale L1 line."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
float4 v = __ldg(reinterpret_cast<const float4*>(wp::address(a, index)));
return wp::vec4(v.x, v.y, v.z, v.w);
#else
return wp::index(a, index);
#endif
""")
def load_vec4_read_only(a: wp.array(dtype=wp.vec4), index: int) -> wp.vec4:
    """a[index] in one 16-byte load through the read-only data cache (``ld.global.nc.v4``): Warp's own
    indexing of a vec4 array compiles to four 4-byte loads, four times the load instructions of a traversal
    that reads seven such rows a node. Only for arrays no thread of the kernel writes."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
__syncthreads();
#endif
""")
def block_barrier():
    """Every thread of the block waits here until all have arrived, and sees their global writes from before
    (``__syncthreads``). For kernels launched as one block whose every thread reaches each barrier; the CPU
    backend runs such a kernel as one thread, where it is a no-op."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return (int)__ldg(reinterpret_cast<const unsigned int*>(wp::address(a, index)));
#else
return (int)wp::index(a, index);
#endif
""")
def load_word_read_only(a: wp.array(dtype=wp.uint32), index: int) -> int:
    """a[index] as an int through the read-only data cache (``ld.global.nc``): for arrays no thread of the
    kernel writes (a page arena between uploads), which the compiler cannot prove beside the kernel's stores."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
uint4 v = __ldg(reinterpret_cast<const uint4*>(wp::address(a, index)));
return wp::vec4i((int)v.x, (int)v.y, (int)v.z, (int)v.w);
#else
return wp::vec4i((int)wp::index(a, index), (int)wp::index(a, index + 1), (int)wp::index(a, index + 2),
                 (int)wp::index(a, index + 3));
#endif
""")
def load_words4_read_only(a: wp.array(dtype=wp.uint32), index: int) -> wp.vec4i:
    """a[index .. index + 3] in one 128-bit read-only load; ``index`` a multiple of 4 (16-byte aligned)."""
    ...
